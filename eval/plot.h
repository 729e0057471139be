// A PNG summary of a trajectory evaluation: top view of the aligned estimate over the ground
// truth (equal aspect) and the ATE error along the ground-truth path. OpenCV drawing only.
#pragma once

#include <filesystem>
#include <string>
#include <utility>
#include <vector>

#include <opencv2/core.hpp>

#include "geometry/so3.h"

namespace hsdslam::eval {

struct TrajectoryPlotOptions {
  int width = 1600;
  int height = 800;
  std::string title;  // drawn above the panels when not empty

  void Check() const;  // throws std::invalid_argument
};

struct TrajectoryPlotData {
  std::vector<geometry::Vec3> gt;           // ground-truth positions
  std::vector<geometry::Vec3> est_aligned;  // estimate positions after alignment
  std::vector<double> errors_m;             // ATE error per pair
  std::vector<double> distance_m;           // ground-truth path distance per pair
};

// The two axes (0 = x, 1 = y, 2 = z) with the largest extent of the ground truth, in index
// order; x and z for a KITTI drive.
std::pair<int, int> TopViewAxes(const std::vector<geometry::Vec3>& points);

// Renders a CV_8UC3 image; throws std::invalid_argument for empty or mismatched input.
cv::Mat RenderTrajectoryPlot(const TrajectoryPlotData& data, const TrajectoryPlotOptions& options);
// Renders and writes a PNG; throws io::IoError when the file cannot be written.
void WriteTrajectoryPlot(const std::filesystem::path& file, const TrajectoryPlotData& data,
                         const TrajectoryPlotOptions& options);

}  // namespace hsdslam::eval
