// The self-supervised and supervised depth losses of train-depth (monodepth2 and FeatDepth forms;
// the consistency term is SC-SfMLearner's normalised difference). Images are N x 3 x H x W in
// [0, 1], depths and disparities N x 1 x H x W; every function is differentiable.
#pragma once

#include <torch/torch.h>

#include <vector>

namespace hsdslam::train {

// Per-pixel (1 - SSIM) / 2 over 3x3 windows with reflection padding, clamped to [0, 1]; N x C x H x
// W.
torch::Tensor SsimDissimilarity(const torch::Tensor& x, const torch::Tensor& y);

// 0.85 (1 - SSIM)/2 + 0.15 |x - y|, averaged over channels: N x 1 x H x W.
torch::Tensor PhotometricError(const torch::Tensor& pred, const torch::Tensor& target);

// Per-pixel minimum over the warped sources' errors; with auto-masking the unwarped sources'
// errors (plus `tie_noise` x N(0,1)) join the minimum, so pixels a static view explains better
// drop out. Returns the mean of the minimum.
torch::Tensor MinReprojectionLoss(const std::vector<torch::Tensor>& warped_errors,
                                  const std::vector<torch::Tensor>& identity_errors, bool automask,
                                  double tie_noise = 1e-5);

// Edge-aware smoothness of the mean-normalised disparity: mean |dx d| e^-|dx I| + mean |dy d|
// e^-|dy I| (image gradient averaged over channels).
torch::Tensor SmoothnessLoss(const torch::Tensor& disp, const torch::Tensor& image);

// Mean of |a - b| / (a + b) over pixels where `valid` (N x 1 x H x W, 0/1) is set.
torch::Tensor DepthConsistencyLoss(const torch::Tensor& projected, const torch::Tensor& sampled,
                                   const torch::Tensor& valid);

// FeatDepth's regulariser terms on features phi (N x C x H x W) and the image at their size.
// Discriminative (to be maximised): mean |grad phi| e^-|grad I| (x and y).
torch::Tensor DiscriminativeTerm(const torch::Tensor& features, const torch::Tensor& image);
// Convergent (to be minimised): mean |grad^2 phi| e^-|grad^2 I| (xx, xy, yx, yy).
torch::Tensor ConvergentTerm(const torch::Tensor& features, const torch::Tensor& image);

// Feature-metric loss: per-pixel minimum over the sources of the channel-mean robust L1
// sqrt(x^2 + 1e-6) between target and warped source features; mean over pixels.
torch::Tensor FeatureMetricLoss(const torch::Tensor& target_features,
                                const std::vector<torch::Tensor>& warped_features);

// Supervision: mean |log d - log d*| over pixels with d* > 0 (0 when there are none).
torch::Tensor SupervisedDepthLoss(const torch::Tensor& depth, const torch::Tensor& reference);

// Scale bias within range: per image, |mean(log d - log d*)| over pixels with 0 < d* < max_range;
// mean over the images that have such pixels (0 when none has). The log-L1 above pulls each image
// towards its median ratio; this pulls its mean to zero. (Meant for a depth tracker's scale; on
// the rendered town it made the sparse tracker's scale worse: docs/TRAINING.md, third stage.)
torch::Tensor ScaleBiasLoss(const torch::Tensor& depth, const torch::Tensor& reference,
                            double max_range);

struct Warp {
  torch::Tensor image;  // the source sampled at the target's pixels
  torch::Tensor depth;  // z of the target's points in the source camera, N x 1 x H x W
  torch::Tensor grid;   // N x H x W x 2 in [-1, 1] (grid_sample convention)
  torch::Tensor valid;  // N x 1 x H x W, 1 where the point lands inside the source, in front
};

// Warps `source` (N x C x h x w at any size: the grid is resolution independent) into the target
// view given the target's depth (N x 1 x H x W), intrinsics K (N x 3 x 3) at the depth's
// resolution, and T_src_tgt (N x 4 x 4).
Warp WarpToTarget(const torch::Tensor& source, const torch::Tensor& depth, const torch::Tensor& K,
                  const torch::Tensor& T_src_tgt);

// Samples `map` (N x C x h x w) at a grid from WarpToTarget.
torch::Tensor Sample(const torch::Tensor& map, const torch::Tensor& grid);

}  // namespace hsdslam::train
