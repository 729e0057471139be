#include "synth/shading.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "synth/random.h"

namespace hsdslam::synth {
namespace {

// Numerical box filter of the periodic pulse, for comparison with the closed form.
float BruteForcePulse(float x, float period, float width, float fw) {
  constexpr int kSamples = 20000;
  int inside = 0;
  for (int k = 0; k < kSamples; ++k) {
    const float y = x - fw / 2 + fw * (static_cast<float>(k) + 0.5f) / kSamples;
    const float r = y - std::floor(y / period) * period;
    inside += r < width;
  }
  return static_cast<float>(inside) / kSamples;
}

TEST(ShadingTest, FilteredPulseIsTheBoxFilteredPattern) {
  for (float x : {-3.7f, -0.2f, 0.0f, 0.13f, 1.49f, 7.31f}) {
    for (float fw : {0.01f, 0.1f, 0.37f, 1.3f}) {
      EXPECT_NEAR(FilteredPulse(x, 0.5f, 0.2f, fw), BruteForcePulse(x, 0.5f, 0.2f, fw), 2e-3f)
          << "x " << x << " fw " << fw;
    }
  }
  // Unfiltered: the pattern itself; very wide filters: the mean.
  EXPECT_EQ(FilteredPulse(0.1f, 0.5f, 0.2f, 0.0f), 1.0f);
  EXPECT_EQ(FilteredPulse(0.3f, 0.5f, 0.2f, 0.0f), 0.0f);
  EXPECT_NEAR(FilteredPulse(12.3f, 0.5f, 0.2f, 50.0f), 0.4f, 1e-6f);
}

TEST(ShadingTest, FilteredRectIsTheOverlapFraction) {
  EXPECT_FLOAT_EQ(FilteredRect(0.5f, 0.0f, 1.0f, 0.2f), 1.0f);
  EXPECT_FLOAT_EQ(FilteredRect(1.0f, 0.0f, 1.0f, 0.2f), 0.5f);
  EXPECT_FLOAT_EQ(FilteredRect(2.0f, 0.0f, 1.0f, 0.2f), 0.0f);
  EXPECT_NEAR(FilteredRect(0.5f, 0.0f, 1.0f, 4.0f), 0.25f, 1e-6f);
}

TEST(ShadingTest, AlbedoStaysInRangeAndSkyHasAGradient) {
  TownOptions opts;
  const Town town = BuildTown(opts, {0, 0}, {1, 1});
  std::mt19937_64 rng(3);
  for (const Material& m : town.materials) {
    for (int k = 0; k < 20; ++k) {
      SurfaceHit h;
      h.p = Eigen::Vector3f(static_cast<float>(Uniform(rng, -50, 50)), static_cast<float>(Uniform(rng, -50, 50)),
                            static_cast<float>(Uniform(rng, 0, 20)));
      h.n = Eigen::Vector3f(0, 0, 1);
      if (k % 2 == 1) h.n = Eigen::Vector3f(k % 4 == 1 ? 1.0f : 0.0f, k % 4 == 1 ? 0.0f : -1.0f, 0);
      h.dir = (Eigen::Vector3f(0.3f, 0.8f, -0.5f) - h.n).normalized();
      h.pixel_size = static_cast<float>(Uniform(rng, 0.001, 0.5));
      const Eigen::Vector3f a = Albedo(m, town.options, h);
      for (int c = 0; c < 3; ++c) {
        EXPECT_TRUE(std::isfinite(a[c]));
        EXPECT_GE(a[c], 0.0f);
        EXPECT_LE(a[c], 1.2f);
      }
    }
  }
  EXPECT_GT(SkyColor(Eigen::Vector3f(0, 0, 1)).z(), 0.7f);
  EXPECT_GT(SkyColor(Eigen::Vector3f(1, 0, 0)).x(), SkyColor(Eigen::Vector3f(0, 0, 1)).x());
}

TEST(RandomTest, DistributionsFromRawBitsAreDeterministicAndSane) {
  std::mt19937_64 a(42), b(42);
  double sum = 0, sum2 = 0, fast = 0, fast2 = 0;
  constexpr int kN = 20000;
  for (int k = 0; k < kN; ++k) {
    const double u = Uniform01(a);
    ASSERT_EQ(u, Uniform01(b));
    ASSERT_GE(u, 0.0);
    ASSERT_LT(u, 1.0);
    const double n = Normal(a), nf = NormalFast(a);
    ASSERT_EQ(n, Normal(b));
    ASSERT_EQ(nf, NormalFast(b));
    sum += n, sum2 += n * n, fast += nf, fast2 += nf * nf;
  }
  EXPECT_NEAR(sum / kN, 0.0, 0.03);
  EXPECT_NEAR(sum2 / kN, 1.0, 0.05);
  EXPECT_NEAR(fast / kN, 0.0, 0.03);
  EXPECT_NEAR(fast2 / kN, 1.0, 0.05);
  EXPECT_NE(HashCombine(1, 2), HashCombine(2, 1));
  const float v = ValueNoise2(1.25f, -3.5f, 9);
  EXPECT_GE(v, -1.0f);
  EXPECT_LE(v, 1.0f);
  EXPECT_EQ(v, ValueNoise2(1.25f, -3.5f, 9));
}

}  // namespace
}  // namespace hsdslam::synth
