#include "train/depth_net.h"

#include <string>

namespace hsdslam::train {
namespace F = torch::nn::functional;

ConvReluImpl::ConvReluImpl(int64_t in, int64_t out, int64_t stride, bool with_relu)
    : relu(with_relu) {
  conv = register_module(
      "conv", torch::nn::Conv2d(torch::nn::Conv2dOptions(in, out, 3).stride(stride).padding(1)));
}

torch::Tensor ConvReluImpl::forward(const torch::Tensor& x) {
  const torch::Tensor y = conv->forward(x);
  return relu ? torch::relu(y) : y;
}

DepthNetImpl::DepthNetImpl() {
  int64_t in = 3;
  for (size_t i = 0; i < kEncoderChannels.size(); ++i) {
    const int64_t c = kEncoderChannels[i];
    enc_a.push_back(register_module("enc_a" + std::to_string(i), ConvRelu(in, c, 2)));
    enc_b.push_back(register_module("enc_b" + std::to_string(i), ConvRelu(c, c, 1)));
    in = c;
  }
  // Level i works at 1/2^i of the input; it upsamples the level below and adds skip i-1.
  for (size_t i = 0; i < kDecoderChannels.size(); ++i) {
    const size_t level = kDecoderChannels.size() - 1 - i;
    const int64_t c = kDecoderChannels[level];
    const int64_t skip = level > 0 ? kEncoderChannels[level - 1] : 0;
    dec_up.push_back(register_module("dec_up" + std::to_string(level), ConvRelu(in, c, 1)));
    dec_merge.push_back(
        register_module("dec_merge" + std::to_string(level), ConvRelu(c + skip, c, 1)));
    in = c;
  }
  for (int s = 0; s < kNumScales; ++s) {
    disp_head.push_back(
        register_module("disp" + std::to_string(s),
                        ConvRelu(kDecoderChannels[static_cast<size_t>(s)], 1, 1, false)));
  }
}

std::vector<torch::Tensor> DepthNetImpl::forward(const torch::Tensor& x) {
  std::vector<torch::Tensor> skips;
  torch::Tensor f = x;
  for (size_t i = 0; i < enc_a.size(); ++i) {
    f = enc_b[i]->forward(enc_a[i]->forward(f));
    skips.push_back(f);
  }
  std::vector<torch::Tensor> disp(kNumScales);
  for (size_t i = 0; i < dec_up.size(); ++i) {
    const size_t level = dec_up.size() - 1 - i;
    f = dec_up[i]->forward(f);
    f = F::interpolate(f, F::InterpolateFuncOptions()
                              .scale_factor(std::vector<double>{2.0, 2.0})
                              .mode(torch::kNearest));
    if (level > 0) f = torch::cat({f, skips[level - 1]}, 1);
    f = dec_merge[i]->forward(f);
    if (level < static_cast<size_t>(kNumScales)) {
      disp[level] = torch::sigmoid(disp_head[level]->forward(f));
    }
  }
  return disp;
}

PoseNetImpl::PoseNetImpl() {
  const std::array<int64_t, 5> widths = {16, 32, 48, 64, 64};
  int64_t in = 6;
  for (size_t i = 0; i < widths.size(); ++i) {
    layers.push_back(register_module("pose" + std::to_string(i), ConvRelu(in, widths[i], 2)));
    in = widths[i];
  }
  head = register_module("head", torch::nn::Conv2d(torch::nn::Conv2dOptions(in, 6, 1)));
}

torch::Tensor PoseNetImpl::forward(const torch::Tensor& pair) {
  torch::Tensor f = pair;
  for (auto& layer : layers) f = layer->forward(f);
  // Small initial motions keep the first warps inside the image.
  return 0.01 * head->forward(f).mean({2, 3});
}

FeatureNetImpl::FeatureNetImpl(int64_t channels) {
  enc1 = register_module("enc1", ConvRelu(3, channels, 2));
  enc2 = register_module("enc2", ConvRelu(channels, channels, 1, false));
  dec1 = register_module("dec1", ConvRelu(channels, channels, 1));
  dec2 = register_module("dec2", ConvRelu(channels, 3, 1, false));
}

torch::Tensor FeatureNetImpl::Encode(const torch::Tensor& x) {
  return enc2->forward(enc1->forward(x));
}

torch::Tensor FeatureNetImpl::Decode(const torch::Tensor& features) {
  const torch::Tensor up =
      F::interpolate(dec1->forward(features), F::InterpolateFuncOptions()
                                                  .scale_factor(std::vector<double>{2.0, 2.0})
                                                  .mode(torch::kNearest));
  return torch::sigmoid(dec2->forward(up));
}

torch::Tensor SigmoidToDepth(const torch::Tensor& sigma, double min_depth, double max_depth) {
  const double lo = 1.0 / max_depth, hi = 1.0 / min_depth;
  return 1.0 / (lo + (hi - lo) * sigma);
}

torch::Tensor PoseVectorToMatrix(const torch::Tensor& vec) {
  const auto n = vec.size(0);
  const torch::Tensor w = vec.slice(1, 0, 3);
  const torch::Tensor t = vec.slice(1, 3, 6);
  const torch::Tensor angle = torch::sqrt((w * w).sum(1, true) + 1e-12);  // N x 1
  const torch::Tensor axis = w / angle;
  const torch::Tensor x = axis.select(1, 0), y = axis.select(1, 1), z = axis.select(1, 2);
  const torch::Tensor zero = torch::zeros_like(x);
  // Skew matrix of the axis, N x 3 x 3.
  const torch::Tensor k = torch::stack({zero, -z, y, z, zero, -x, -y, x, zero}, 1).view({n, 3, 3});
  const torch::Tensor s = torch::sin(angle).view({n, 1, 1}), c = torch::cos(angle).view({n, 1, 1});
  const torch::Tensor eye = torch::eye(3, vec.options()).expand({n, 3, 3});
  const torch::Tensor r = eye + s * k + (1 - c) * torch::bmm(k, k);
  const torch::Tensor top = torch::cat({r, t.unsqueeze(2)}, 2);  // N x 3 x 4
  const torch::Tensor bottom =
      torch::tensor({0.0, 0.0, 0.0, 1.0}, vec.options()).view({1, 1, 4}).expand({n, 1, 4});
  return torch::cat({top, bottom}, 1);
}

}  // namespace hsdslam::train
