// Training of the depth network on frame triplets: the losses of losses.h on switches with weights,
// known poses or a pose network, Adam, checkpoints that resume to the same weights as an
// uninterrupted run (every random draw is seeded by the seed and the step), and a loss log.
#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <filesystem>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "train/depth_net.h"
#include "train/triplets.h"

namespace hsdslam::train {

enum class PoseSource { kKnown, kNetwork };

// A weight of 0 switches a term off.
struct LossWeights {
  double photometric = 1.0;  // SSIM + L1 with per-pixel minimum reprojection
  bool automask = true;      // monodepth2's auto-masking of static pixels
  double smoothness = 1e-3;  // edge-aware, divided by 2^scale
  double consistency = 0.0;  // depth consistency with the neighbours' own depth
  double feature_metric =
      0.0;  // FeatDepth's loss on auto-encoder features (trains the encoder too)
  double feature_dis = 1e-3, feature_cvt = 1e-3;  // its discriminative / convergent terms
  double supervised = 0.0;                        // log-L1 to exact or LiDAR depth
  double scale_bias = 0.0;         // |mean log ratio| to that depth within scale_bias_range
  double scale_bias_range = 40.0;  // m: where a depth tracker reads the depth
  // The terms that read the sequences' depth maps (and make the output metric).
  bool NeedsReferenceDepth() const { return supervised + scale_bias > 0; }
};

struct TrainOptions {
  int height = 96, width = 320;  // multiples of kSizeMultiple
  double min_depth = 0.1, max_depth = 100.0;
  // Depth the untrained network predicts everywhere (the disparity heads' bias): a road scene's
  // typical depth, so that the first warps are of the right size.
  double initial_depth = 10.0;
  PoseSource pose = PoseSource::kKnown;
  LossWeights loss;
  int batch = 4;
  int epochs = 1;
  int64_t max_steps = 0;  // stop after this many steps in all (0: epochs decide)
  double learning_rate = 2e-4;
  uint64_t seed = 1;
  int threads = 0;  // torch intra-op threads, 0 = its default
  // Normalisation of the network input after scaling pixels to [0, 1] (RGB order).
  double mean = 0.45, stddev = 0.225;
  // Throws std::invalid_argument naming the bad option.
  void Check() const;
};

struct StepReport {
  int64_t step = 0;  // 1-based count of steps done
  int64_t total_steps = 0;
  int epoch = 0;
  double total = 0.0;
  std::map<std::string, double> terms;  // the unweighted value of every active term
};

class Trainer {
 public:
  // `data` must outlive the trainer. Throws std::invalid_argument when the data cannot feed the
  // options (no poses for known poses, no depth for supervision, image size not the options').
  Trainer(TrainOptions options, const TripletData& data);

  int64_t StepsPerEpoch() const;
  int64_t TotalSteps() const;
  int64_t StepsDone() const { return step_; }

  // One optimisation step on the next batch of the seeded schedule.
  StepReport Step();

  // torch archive with the networks, the optimiser state, the step and the options' sizes.
  // Saving writes a temporary file and renames it, so a killed run leaves the previous one.
  void SaveCheckpoint(const std::filesystem::path& file) const;
  // Throws io::IoError naming the file when it is missing, corrupt or from another configuration.
  void LoadCheckpoint(const std::filesystem::path& file);

  DepthNet& depth_net() { return depth_; }
  const TrainOptions& options() const { return options_; }

  // Depth at full input resolution for images (N x 3 x H x W RGB in [0, 1]).
  torch::Tensor PredictDepth(const torch::Tensor& rgb);

 private:
  struct Batch;
  Batch MakeBatch(const std::vector<size_t>& triplets) const;
  std::vector<size_t> BatchIndices(int64_t step) const;
  torch::Tensor Normalise(const torch::Tensor& rgb) const;
  std::pair<torch::Tensor, torch::Tensor> SourcePoses(const Batch& b);
  torch::Tensor Losses(const Batch& b, StepReport& report);
  torch::Tensor FeatureLosses(const Batch& b, const torch::Tensor& depth,
                              const torch::Tensor& T_prev, const torch::Tensor& T_next,
                              StepReport& report);

  TrainOptions options_;
  const TripletData& data_;
  DepthNet depth_{nullptr};
  PoseNet pose_{nullptr};
  FeatureNet features_{nullptr};
  std::unique_ptr<torch::optim::Adam> optimizer_;
  int64_t step_ = 0;
};

// Loss log: one CSV row per step (step, epoch, total, terms in name order).
void AppendLossLog(const std::filesystem::path& file, const StepReport& report);
// Keeps the rows of steps <= `last_step` (after a resume from that step).
void TruncateLossLog(const std::filesystem::path& file, int64_t last_step);
// Draws the total loss of the log (and its running mean) with cv::line into a PNG.
void PlotLossCurve(const std::filesystem::path& log, const std::filesystem::path& png);

}  // namespace hsdslam::train
