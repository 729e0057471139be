// The trainable networks of train-depth: a small encoder-decoder depth network with skip
// connections and sigmoid disparity at four scales, a pose network for two frames, and the
// feature auto-encoder of the feature-metric loss. Sized for a CPU (a few hundred thousand
// weights).
#pragma once

#include <torch/torch.h>

#include <array>
#include <vector>

namespace hsdslam::train {

// Channel widths of the encoder stages (strides 2..32) and of the decoder levels (full res..1/16).
inline constexpr std::array<int64_t, 5> kEncoderChannels = {16, 24, 40, 64, 96};
inline constexpr std::array<int64_t, 5> kDecoderChannels = {16, 16, 24, 40, 64};
inline constexpr int kNumScales = 4;  // disparity outputs at 1, 1/2, 1/4, 1/8 of the input
inline constexpr int kSizeMultiple = 32;

// conv3x3 (stride s, zero padding 1) followed by ReLU; the only layer the ONNX export must know.
struct ConvReluImpl : torch::nn::Module {
  ConvReluImpl(int64_t in, int64_t out, int64_t stride, bool relu = true);
  torch::Tensor forward(const torch::Tensor& x);
  torch::nn::Conv2d conv{nullptr};
  bool relu;
};
TORCH_MODULE(ConvRelu);

// Input: N x 3 x H x W, already normalised; H and W multiples of kSizeMultiple. Output: sigmoid
// disparity sigma in (0, 1) at kNumScales scales, index 0 = full resolution.
struct DepthNetImpl : torch::nn::Module {
  DepthNetImpl();
  std::vector<torch::Tensor> forward(const torch::Tensor& x);
  std::vector<ConvRelu> enc_a, enc_b;       // per stage: stride-2 conv, conv
  std::vector<ConvRelu> dec_up, dec_merge;  // per level: conv before upsampling, after the skip
  std::vector<ConvRelu> disp_head;          // per scale: conv to one channel (no ReLU)
};
TORCH_MODULE(DepthNet);

// Two frames (N x 6 x H x W, normalised) -> N x 6 (axis-angle, translation) of T_src_tgt.
struct PoseNetImpl : torch::nn::Module {
  PoseNetImpl();
  torch::Tensor forward(const torch::Tensor& pair);
  std::vector<ConvRelu> layers;
  torch::nn::Conv2d head{nullptr};
};
TORCH_MODULE(PoseNet);

// Features phi at half resolution (for the feature-metric loss) and the image rebuilt from them.
struct FeatureNetImpl : torch::nn::Module {
  explicit FeatureNetImpl(int64_t channels = 16);
  torch::Tensor Encode(const torch::Tensor& x);
  torch::Tensor Decode(const torch::Tensor& features);
  ConvRelu enc1{nullptr}, enc2{nullptr}, dec1{nullptr}, dec2{nullptr};
};
TORCH_MODULE(FeatureNet);

// Depth from the sigmoid output: 1 / (1/max + (1/min - 1/max) sigma).
torch::Tensor SigmoidToDepth(const torch::Tensor& sigma, double min_depth, double max_depth);

// Axis-angle + translation (N x 6) -> N x 4 x 4 rigid transforms (Rodrigues).
torch::Tensor PoseVectorToMatrix(const torch::Tensor& vec);

}  // namespace hsdslam::train
