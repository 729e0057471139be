// Headless renders of the surfel map to colour images (the model seen from a pose, and a
// bird's-eye view of the whole map), drawn with the prediction's disc splatting.
#pragma once

#include <filesystem>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "dense/surfel_map.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::dense {

struct RenderOptions {
  // Only surfels with at least this confidence (< 0: the map's c_stable, i.e. stable only).
  float min_confidence = -1.0f;
  float max_depth = 500.0f;
  // Discs are drawn at least this many pixels in radius at their depth, so that a far view of
  // small surfels is not full of holes (0 = their true radius).
  float min_radius_px = 0.0f;
  cv::Vec3b background{40, 40, 40};  // BGR
  void Check() const;
};

// The surfels' colours seen from T_world_cam (any age: active and inactive), CV_8UC3 BGR with
// the camera's size; pixels that see no surfel hold the background.
cv::Mat RenderView(const SurfelMap& map, const geometry::PinholeCamera& camera,
                   const geometry::SE3& T_world_cam, const RenderOptions& options);

struct BirdseyeOptions {
  int width_px = 1200;  // along the longer extent of the map on the ground
  int max_height_px = 1200;
  // Narrow field of view from far above: close to an orthographic view.
  double fov_deg = 10.0;
  // Extent from these quantiles of the surfel positions (robust to a few stray surfels).
  double extent_quantile = 0.01;
  double margin = 0.05;  // fraction of the extent added on each side
  RenderOptions render{-1.0f, 1e6f, 1.0f, {40, 40, 40}};
  void Check() const;
};

struct BirdseyeView {
  cv::Mat image;  // CV_8UC3 BGR; empty when the map has no surfel passing the filter
  geometry::PinholeCamera camera;
  geometry::SE3 T_world_cam;
  double metres_per_px = 0.0;  // on the ground plane through the map's centre
};

// The map seen from above along -up_world (e.g. the first camera's -y for a KITTI-like or an
// upright hand-held start), framed to the quantile extent of the rendered surfels.
BirdseyeView RenderBirdseye(const SurfelMap& map, const Eigen::Vector3d& up_world,
                            const BirdseyeOptions& options);

// Writes a CV_8UC3 image as PNG; throws io::IoError when it cannot.
void WritePng(const std::filesystem::path& path, const cv::Mat& image);

}  // namespace hsdslam::dense
