// The depth options shared by every command that consumes depth:
//   --depth SOURCE [--model FILE.onnx] [--depth-dir DIR] [--scale lidar|ground|sparse|none] ...
// AddDepthOptions registers them on a subcommand; MakeDepthSourceFromCli builds and checks the
// source for a sequence (failing before the first frame when the sequence cannot feed it).
#pragma once

#include <CLI/CLI.hpp>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "depth/depth_source.h"
#include "io/sequence.h"

namespace hsdslam::app {

inline constexpr int kMetricNetworkGroundWindow = 20;

struct DepthCliOptions {
  std::string source = "network";
  std::string model;
  std::string depth_dir;
  std::string scale;  // empty: ground for the network when the camera height is known, else none
  int scale_window = 1;  // kMetricNetworkGroundWindow for a metric network's --scale ground
  std::string scale_reference;
  std::string lidar_fit = "relative";
  double camera_height = 0.0;  // 0: the sequence's own (KITTI 1.65 m)
  std::string ground_normal = "fit";
  std::vector<int> input_size = {192, 640};
  int size_multiple = 0;  // 0: from the model's file name, else 1
  std::string resize = "stretch";
  std::string channels = "rgb";
  std::string output_kind = "depth";
  std::vector<double> mean = {0.0, 0.0, 0.0};
  std::vector<double> stddev = {1.0, 1.0, 1.0};
  double pixel_scale = 1.0 / 255.0;
  double net_baseline = 0.0;
  int output_index = 0;
  double min_depth = 1e-3;
  double max_depth = 0.0;
  std::string backend = "opencv";
  std::string target = "cpu";
  double png_scale = 256.0;
  double relative_sigma = depth::DepthSourceOptions{}.relative_sigma;
  int num_disparities = 128;
  int block_size = 5;
  // Whether a flag was on the command line (set by AddDepthOptions); network flags not given
  // leave the model's metadata in force. Empty: every flag counts as given.
  std::function<bool(const std::string&)> given;
};

void AddDepthOptions(CLI::App& sub, DepthCliOptions& options);

// The library options the CLI options stand for, resolved against `seq` (auto scale method,
// camera height, sparse reference). Throws std::invalid_argument with the option's name.
depth::DepthSourceOptions ResolveDepthOptions(const DepthCliOptions& options,
                                              const io::Sequence& seq);

std::unique_ptr<depth::DepthSource> MakeDepthSourceFromCli(const DepthCliOptions& options,
                                                           const io::Sequence& seq);

}  // namespace hsdslam::app
