#include "geometry/umeyama.h"

#include <random>

#include <gtest/gtest.h>

namespace hsdslam::geometry {
namespace {

std::vector<Vec3> RandomPoints(std::mt19937& rng, int n) {
  std::normal_distribution<double> g(0.0, 5.0);
  std::vector<Vec3> pts;
  for (int i = 0; i < n; ++i) pts.emplace_back(g(rng), g(rng), g(rng));
  return pts;
}

TEST(Umeyama, RecoversAKnownSimilarity) {
  std::mt19937 rng(21);
  const std::vector<Vec3> src = RandomPoints(rng, 50);
  const Sim3 truth(SO3::Exp(Vec3(0.4, -0.3, 1.2)), Vec3(3, -2, 10), 2.5);
  std::vector<Vec3> dst;
  for (const Vec3& p : src) dst.push_back(truth * p);

  const AlignmentResult sim = UmeyamaAlign(src, dst, /*with_scale=*/true);
  EXPECT_NEAR(sim.T_dst_src.Scale(), 2.5, 1e-10);
  EXPECT_TRUE(sim.T_dst_src.Matrix().isApprox(truth.Matrix(), 1e-10));
  EXPECT_NEAR(sim.rmse, 0.0, 1e-9);

  // Without scale the best rigid fit leaves a residual and reports scale 1.
  const AlignmentResult rigid = UmeyamaAlign(src, dst, /*with_scale=*/false);
  EXPECT_EQ(rigid.T_dst_src.Scale(), 1.0);
  EXPECT_GT(rigid.rmse, 1.0);
  EXPECT_TRUE(rigid.T_dst_src.Rotation().Matrix().isApprox(truth.Rotation().Matrix(), 1e-9));
}

TEST(Umeyama, RigidFitWithNoiseIsClose) {
  std::mt19937 rng(22);
  const std::vector<Vec3> src = RandomPoints(rng, 500);
  const SE3 truth(SO3::Exp(Vec3(-0.2, 0.1, 0.05)), Vec3(1, 2, 3));
  std::normal_distribution<double> noise(0.0, 0.01);
  std::vector<Vec3> dst;
  for (const Vec3& p : src) dst.push_back(truth * p + Vec3(noise(rng), noise(rng), noise(rng)));
  const AlignmentResult r = UmeyamaAlign(src, dst, false);
  EXPECT_LT((r.T_dst_src.Translation() - truth.Translation()).norm(), 0.01);
  EXPECT_NEAR(r.rmse, 0.01 * std::sqrt(3.0), 0.003);
}

TEST(Umeyama, RejectsBadInput) {
  std::vector<Vec3> two = {Vec3(0, 0, 0), Vec3(1, 0, 0)};
  EXPECT_THROW(UmeyamaAlign(two, two, false), std::invalid_argument);
  std::vector<Vec3> three = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 1, 0)};
  EXPECT_THROW(UmeyamaAlign(three, two, false), std::invalid_argument);
  std::vector<Vec3> same(5, Vec3(1, 1, 1));
  EXPECT_THROW(UmeyamaAlign(same, same, true), std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::geometry
