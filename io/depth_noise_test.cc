#include "io/depth_noise.h"

#include <gtest/gtest.h>

#include <stdexcept>

namespace hsdslam::io {
namespace {

TEST(DepthNoise, StructuredLightIsNguyensQuadratic) {
  const DepthNoiseModel m = DepthNoiseModel::StructuredLight();
  EXPECT_NO_THROW(m.Check());
  for (double z : {0.5, 1.0, 2.0, 3.5}) {
    EXPECT_NEAR(m.Sigma(z), 0.0012 + 0.0019 * (z - 0.4) * (z - 0.4), 1e-12) << z;
    EXPECT_NEAR(m.SigmaF(static_cast<float>(z)), m.Sigma(z), 1e-6) << z;
  }
  EXPECT_NEAR(m.Sigma(0.4), 0.0012, 1e-12);  // the minimum (and floor) at 0.4 m
  EXPECT_EQ(m.kind, DepthNoiseKind::kStructuredLight);
}

TEST(DepthNoise, StereoGrowsWithTheSquareOfRange) {
  // KITTI: f b = 386 px m; 0.25 px of disparity error is 0.26 m at 20 m.
  const DepthNoiseModel m = DepthNoiseModel::Stereo(0.25, 386.0);
  EXPECT_NEAR(m.Sigma(20.0), 400.0 * 0.25 / 386.0, 1e-12);
  EXPECT_NEAR(m.Sigma(40.0) / m.Sigma(20.0), 4.0, 1e-9);
  EXPECT_THROW(DepthNoiseModel::Stereo(0.0, 386.0), std::invalid_argument);
}

TEST(DepthNoise, RelativeAndConstant) {
  const DepthNoiseModel r = DepthNoiseModel::Relative(0.05);
  EXPECT_NEAR(r.Sigma(10.0), 0.5, 1e-12);
  EXPECT_NEAR(r.Sigma(0.0), 1e-3, 1e-12);  // floor
  EXPECT_THROW(DepthNoiseModel::Relative(0.0), std::invalid_argument);
  EXPECT_THROW(DepthNoiseModel::Relative(1.5), std::invalid_argument);
  const DepthNoiseModel c = DepthNoiseModel::Constant(0.02);
  EXPECT_DOUBLE_EQ(c.Sigma(1.0), 0.02);
  EXPECT_DOUBLE_EQ(c.Sigma(50.0), 0.02);
  EXPECT_NE(r.Describe().find("relative"), std::string::npos);
  EXPECT_NE(c.Describe().find("constant"), std::string::npos);
  const DepthNoiseModel e = DepthNoiseModel::Exact();
  EXPECT_EQ(e.kind, DepthNoiseKind::kExact);
  EXPECT_DOUBLE_EQ(e.Sigma(0.5), 0.005);
  EXPECT_NEAR(e.Sigma(20.0), 0.1, 1e-12);
}

TEST(DepthNoise, CheckRejectsModelsThatFallWithRange) {
  DepthNoiseModel m;
  m.c0 = 0.1;
  m.c1 = -0.01;
  m.c2 = 0.0;
  EXPECT_THROW(m.Check(), std::invalid_argument);
  m = DepthNoiseModel{};
  m.floor = 0.0;
  EXPECT_THROW(m.Check(), std::invalid_argument);
  m = DepthNoiseModel{};
  m.c2 = -1.0;
  EXPECT_THROW(m.Check(), std::invalid_argument);
}

// The configuration placeholder is never a model a run can use.
TEST(DepthNoise, FromSourceMustBeResolved) {
  const DepthNoiseModel m = DepthNoiseModel::FromSource();
  EXPECT_TRUE(m.IsFromSource());
  EXPECT_THROW(m.Check(), std::invalid_argument);
  EXPECT_EQ(DepthNoiseKindName(m.kind), "from-source");
}

}  // namespace
}  // namespace hsdslam::io
