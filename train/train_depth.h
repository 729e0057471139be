// The train-depth job without torch in its interface (for the hsdslam program): load the
// sequences, train with checkpoints and resume, log the losses, draw the curve, export ONNX.
//   OUT/checkpoint.pt   networks + optimiser + step (written every checkpoint_every steps)
//   OUT/loss.csv        one row per step; OUT/loss_curve.png its plot
//   OUT/depth.onnx      the depth network with its metadata (see onnx_export.h)
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <string>
#include <vector>

namespace hsdslam::train {

struct TrainDepthJob {
  std::vector<std::filesystem::path> data;
  std::filesystem::path out;
  int height = 96, width = 320;
  int epochs = 1;
  int64_t max_steps = 0;
  int batch = 4;
  int gap = 1;
  size_t max_frames = 0;
  double learning_rate = 2e-4;
  uint64_t seed = 1;
  bool resume = false;
  // Not with resume: start the depth network from an exported model's weights (ImportDepthNetOnnx).
  std::filesystem::path init_model;
  bool pose_network = false;  // else the sequences' known poses
  int threads = 0;
  int64_t checkpoint_every = 200;
  // Loss weights, 0 = off (see LossWeights).
  double w_photometric = 1.0, w_smoothness = 1e-3, w_consistency = 0.0, w_feature_metric = 0.0,
         w_feature_dis = 1e-3, w_feature_cvt = 1e-3, w_supervised = 0.0, w_scale_bias = 0.0,
         scale_bias_range = 40.0;
  bool automask = true;
  double min_depth = 0.1, max_depth = 100.0;
  std::string command_line;  // recorded in the model's doc string
};

struct TrainProgress {
  int64_t step = 0, total_steps = 0;
  int epoch = 0;
  double total = 0.0, seconds_per_step = 0.0;
  std::map<std::string, double> terms;
};

struct TrainDepthResult {
  int64_t steps = 0;
  double seconds = 0.0;  // training steps only
  std::filesystem::path onnx, checkpoint, loss_curve;
};

// Throws io::IoError naming the file for bad data or checkpoints, std::invalid_argument for bad
// options.
TrainDepthResult RunTrainDepth(const TrainDepthJob& job,
                               const std::function<void(const std::string&)>& log,
                               const std::function<void(const TrainProgress&)>& progress);

}  // namespace hsdslam::train
