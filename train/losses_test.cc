#include "train/losses.h"

#include <gtest/gtest.h>

#include <cmath>

#include "train/depth_net.h"

namespace hsdslam::train {
namespace {

torch::Tensor Map(std::vector<float> values, int64_t h, int64_t w, int64_t c = 1) {
  return torch::tensor(values).view({1, c, h, w});
}

class LossTest : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::set_num_threads(1);
    torch::manual_seed(7);
  }
};

TEST_F(LossTest, SsimOfConstantImagesIsTheMeanTerm) {
  // Zero variances leave (2ab + C1) / (a^2 + b^2 + C1): (1 - 0.2401 / 0.4001) / 2.
  // Double precision: in float, E[x^2] - E[x]^2 leaves ~1e-8 next to C2 = 9e-4.
  const auto dbl = torch::TensorOptions().dtype(torch::kDouble);
  const auto d =
      SsimDissimilarity(torch::full({1, 3, 4, 5}, 0.2, dbl), torch::full({1, 3, 4, 5}, 0.6, dbl));
  EXPECT_NEAR(d.min().item<double>(), 0.1999500125, 1e-6);
  EXPECT_NEAR(d.max().item<double>(), 0.1999500125, 1e-6);
  EXPECT_NEAR(SsimDissimilarity(d, d).max().item<double>(), 0.0, 1e-6);
}

TEST_F(LossTest, SsimCentreWindowOfA3x3Image) {
  // The centre pixel's window is the whole image; value from the SSIM formula by hand.
  const auto x = Map({0, 0.1f, 0.2f, 0.3f, 0.4f, 0.5f, 0.6f, 0.7f, 0.8f}, 3, 3);
  const auto y = Map({0.9f, 0.1f, 0.3f, 0.2f, 0.5f, 0.7f, 0.4f, 0.8f, 0.6f}, 3, 3);
  EXPECT_NEAR(SsimDissimilarity(x, y)[0][0][1][1].item<double>(), 0.36751945, 1e-5);
}

TEST_F(LossTest, PhotometricErrorMixesSsimAndL1) {
  const auto dbl = torch::TensorOptions().dtype(torch::kDouble);
  const auto e =
      PhotometricError(torch::full({1, 3, 4, 4}, 0.2, dbl), torch::full({1, 3, 4, 4}, 0.6, dbl));
  EXPECT_EQ(e.size(1), 1);
  EXPECT_NEAR(e.mean().item<double>(), 0.85 * 0.1999500125 + 0.15 * 0.4, 1e-6);
}

TEST_F(LossTest, MinimumReprojectionWithAndWithoutAutomask) {
  const auto a = Map({1, 5, 2, 0.5f}, 1, 4), b = Map({3, 4, 1, 2}, 1, 4);
  const auto id = Map({0.5f, 9, 9, 0.1f}, 1, 4);
  // Minima 1, 4, 1, 0.5 -> 1.625; with the identity error 0.5, 4, 1, 0.1 -> 1.4.
  EXPECT_NEAR(MinReprojectionLoss({a, b}, {id}, false).item<double>(), 1.625, 1e-6);
  EXPECT_NEAR(MinReprojectionLoss({a, b}, {id}, true, 0.0).item<double>(), 1.4, 1e-6);
  EXPECT_NEAR(MinReprojectionLoss({a, b}, {id}, true).item<double>(), 1.4, 1e-4);
}

TEST_F(LossTest, EdgeAwareSmoothness) {
  // d / mean(d) = [.4 .8; 1.2 1.6]: |dx| = .4 weighted e^-1 by the image's x edge, |dy| = .8.
  const auto disp = Map({1, 2, 3, 4}, 2, 2);
  EXPECT_NEAR(SmoothnessLoss(disp, torch::zeros({1, 3, 2, 2})).item<double>(), 1.2, 1e-6);
  const auto image = Map({0, 1, 0, 1}, 2, 2);
  EXPECT_NEAR(SmoothnessLoss(disp, image).item<double>(), 0.4 * std::exp(-1.0) + 0.8, 1e-6);
}

TEST_F(LossTest, DepthConsistencyOverValidPixels) {
  const auto a = Map({1, 2}, 1, 2), b = Map({3, 2}, 1, 2);
  EXPECT_NEAR(DepthConsistencyLoss(a, b, Map({1, 1}, 1, 2)).item<double>(), 0.25, 1e-6);
  EXPECT_NEAR(DepthConsistencyLoss(a, b, Map({1, 0}, 1, 2)).item<double>(), 0.5, 1e-6);
  EXPECT_NEAR(DepthConsistencyLoss(a, b, Map({0, 0}, 1, 2)).item<double>(), 0.0, 1e-9);
}

TEST_F(LossTest, FeatureRegulariserTerms) {
  // phi = [0 1; 2 4] on a flat image: dx = 1, 2 (mean 1.5), dy = 2, 3 (mean 2.5).
  const auto flat = torch::zeros({1, 3, 3, 3});
  EXPECT_NEAR(DiscriminativeTerm(Map({0, 1, 2, 4}, 2, 2), flat.slice(2, 0, 2).slice(3, 0, 2))
                  .item<double>(),
              4.0, 1e-6);
  // phi = u v: phi_xx = phi_yy = 0, phi_xy = phi_yx = 1.
  const auto uv = Map({0, 0, 0, 0, 1, 2, 0, 2, 4}, 3, 3);
  EXPECT_NEAR(ConvergentTerm(uv, flat).item<double>(), 2.0, 1e-6);
  // phi = u^2: phi_xx = 2 only.
  EXPECT_NEAR(ConvergentTerm(Map({0, 1, 4, 0, 1, 4, 0, 1, 4}, 3, 3), flat).item<double>(), 2.0,
              1e-6);
}

TEST_F(LossTest, FeatureMetricTakesTheRobustMinimum) {
  const auto target = torch::zeros({1, 1, 1, 2});
  const auto loss = FeatureMetricLoss(target, {Map({3, 0}, 1, 2), Map({4, 0}, 1, 2)});
  EXPECT_NEAR(loss.item<double>(), (std::sqrt(9 + 1e-6) + std::sqrt(1e-6)) / 2, 1e-6);
}

TEST_F(LossTest, SupervisionIgnoresPixelsWithoutReference) {
  const auto loss = SupervisedDepthLoss(Map({2, 4, 1}, 1, 3), Map({1, 4, 0}, 1, 3));
  EXPECT_NEAR(loss.item<double>(), std::log(2.0) / 2, 1e-6);
}

TEST_F(LossTest, ScaleBiasIsTheMeanLogRatioInRangePerImage) {
  // Image 1: ratios 4 and 2 in range (mean log 1.5 log 2; 50 m is out of range). Image 2: one
  // ratio 1/2 in range. Image 3: nothing in range, left out of the mean. Ratios of opposite sign
  // cancel within an image: that is the bias, not the error.
  const auto depth = torch::cat({Map({4, 2, 8}, 1, 3), Map({1, 1, 1}, 1, 3), Map({3, 3, 3}, 1, 3)});
  const auto ref =
      torch::cat({Map({1, 1, 50}, 1, 3), Map({2, 0, 60}, 1, 3), Map({0, 0, 45}, 1, 3)});
  EXPECT_NEAR(ScaleBiasLoss(depth, ref, 40.0).item<double>(), 1.25 * std::log(2.0), 1e-6);
  const auto balanced = ScaleBiasLoss(Map({2, 1}, 1, 2), Map({1, 2}, 1, 2), 40.0);
  EXPECT_NEAR(balanced.item<double>(), 0.0, 1e-6);
  EXPECT_EQ(ScaleBiasLoss(Map({2}, 1, 1), Map({0}, 1, 1), 40.0).item<double>(), 0.0);
}

TEST_F(LossTest, WarpShiftsAFrontoParallelPlane) {
  // Plane at z = 2, f = 10: a source camera 0.2 m to the right sees the target's pixel u at u - 1.
  const int64_t h = 4, w = 6;
  const auto K = Map({10, 0, 2.5f, 0, 10, 1.5f, 0, 0, 1}, 3, 3).view({1, 3, 3});
  auto T = torch::eye(4).unsqueeze(0).clone();
  T[0][0][3] = -0.2f;  // T_src_tgt: p_src = p_tgt - (0.2, 0, 0)
  const auto source = torch::arange(w, torch::kFloat).view({1, 1, 1, w}).expand({1, 1, h, w});
  const Warp warp = WarpToTarget(source, torch::full({1, 1, h, w}, 2.0), K, T);
  for (int64_t u = 1; u < w; ++u) {
    EXPECT_NEAR(warp.image[0][0][2][u].item<double>(), u - 1, 1e-4) << u;
    EXPECT_EQ(warp.valid[0][0][2][u].item<float>(), 1.0f);
  }
  EXPECT_NEAR(warp.depth.mean().item<double>(), 2.0, 1e-6);
  const Warp same =
      WarpToTarget(source, torch::full({1, 1, h, w}, 2.0), K, torch::eye(4).unsqueeze(0));
  EXPECT_NEAR((same.image - source).abs().max().item<double>(), 0.0, 1e-5);
}

TEST_F(LossTest, PoseVectorIsRodrigues) {
  const auto m =
      PoseVectorToMatrix(Map({0, 0, static_cast<float>(M_PI / 2), 1, 2, 3}, 1, 6).view({1, 6}));
  const auto expected =
      Map({0, -1, 0, 1, 1, 0, 0, 2, 0, 0, 1, 3, 0, 0, 0, 1}, 4, 4).view({1, 4, 4});
  EXPECT_NEAR((m - expected).abs().max().item<double>(), 0.0, 1e-6);
}

TEST_F(LossTest, GradientsThroughNetworkAndLossesAreFinite) {
  DepthNet net;
  const auto image = torch::rand({1, 3, 32, 64});
  const auto disp = net->forward(image);
  ASSERT_EQ(disp.size(), static_cast<size_t>(kNumScales));
  EXPECT_EQ(disp[0].sizes(), torch::IntArrayRef({1, 1, 32, 64}));
  EXPECT_EQ(disp[3].sizes(), torch::IntArrayRef({1, 1, 4, 8}));
  const auto depth = SigmoidToDepth(disp[0], 0.1, 100.0);
  const auto K = Map({30, 0, 32, 0, 30, 16, 0, 0, 1}, 3, 3).view({1, 3, 3});
  PoseNet pose;
  const auto T = PoseVectorToMatrix(pose->forward(torch::cat({image, image.flip(3)}, 1)));
  const Warp warp = WarpToTarget(image.flip(3), depth, K, T);
  const auto loss = MinReprojectionLoss({PhotometricError(warp.image, image)},
                                        {PhotometricError(image.flip(3), image)}, true) +
                    SmoothnessLoss(disp[0], image) +
                    SupervisedDepthLoss(depth, torch::full_like(depth, 5.0)) +
                    ScaleBiasLoss(depth, torch::full_like(depth, 5.0), 40.0) +
                    DepthConsistencyLoss(warp.depth, depth, warp.valid);
  torch::Tensor all_scales = loss;
  for (size_t s = 1; s < disp.size(); ++s) {
    const auto small = torch::nn::functional::avg_pool2d(
        image, torch::nn::functional::AvgPool2dFuncOptions(int64_t{1} << s));
    all_scales = all_scales + SmoothnessLoss(disp[s], small);
  }
  all_scales.backward();
  for (const auto& p : net->parameters()) {
    ASSERT_TRUE(p.grad().defined());
    EXPECT_TRUE(torch::isfinite(p.grad()).all().item<bool>());
  }
  for (const auto& p : pose->parameters())
    EXPECT_TRUE(torch::isfinite(p.grad()).all().item<bool>());
}

}  // namespace
}  // namespace hsdslam::train
