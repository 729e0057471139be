#include "geometry/se3.h"

#include <random>

#include <unsupported/Eigen/MatrixFunctions>
#include <gtest/gtest.h>

namespace hsdslam::geometry {
namespace {

Vec6 RandomTwist(std::mt19937& rng) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Vec6 xi;
  for (int i = 0; i < 6; ++i) xi(i) = u(rng);
  return xi;
}

Mat4 Generator(const Vec6& xi) {
  Mat4 X = Mat4::Zero();
  X.topLeftCorner<3, 3>() = Hat(xi.tail<3>());
  X.topRightCorner<3, 1>() = xi.head<3>();
  return X;
}

TEST(SE3, ExpMatchesTheMatrixExponential) {
  std::mt19937 rng(3);
  for (int i = 0; i < 50; ++i) {
    const Vec6 xi = RandomTwist(rng);
    const Mat4 expected = Generator(xi).exp();
    EXPECT_TRUE(SE3::Exp(xi).Matrix().isApprox(expected, 1e-10));
  }
}

TEST(SE3, LogInvertsExp) {
  std::mt19937 rng(4);
  for (int i = 0; i < 100; ++i) {
    const Vec6 xi = RandomTwist(rng);
    EXPECT_TRUE(SE3::Exp(xi).Log().isApprox(xi, 1e-9));
  }
  EXPECT_TRUE(SE3().Log().isZero());
}

TEST(SE3, ComposeAndInverse) {
  std::mt19937 rng(5);
  const SE3 A = SE3::Exp(RandomTwist(rng));
  const SE3 B = SE3::Exp(RandomTwist(rng));
  const Vec3 p(0.3, -1.2, 4.0);
  EXPECT_TRUE(((A * B) * p).isApprox(A * (B * p)));
  EXPECT_TRUE((A * A.Inverse()).Matrix().isApprox(Mat4::Identity(), 1e-12));
  EXPECT_TRUE((A * B).Matrix().isApprox(A.Matrix() * B.Matrix(), 1e-12));
  EXPECT_TRUE(SE3(A.Matrix()).Matrix().isApprox(A.Matrix(), 1e-12));
  EXPECT_TRUE(SE3::FromMatrix34(A.Matrix34()).Matrix().isApprox(A.Matrix(), 1e-12));
}

TEST(SE3, AdjointMovesTwistsAcrossFrames) {
  std::mt19937 rng(6);
  const SE3 T = SE3::Exp(RandomTwist(rng));
  const Vec6 xi = 0.3 * RandomTwist(rng);
  const SE3 lhs = SE3::Exp(T.Adjoint() * xi);
  const SE3 rhs = T * SE3::Exp(xi) * T.Inverse();
  EXPECT_TRUE(lhs.Matrix().isApprox(rhs.Matrix(), 1e-10));
}

TEST(SE3, InterpolationEndpointsAndMidpoint) {
  const SE3 a(SO3::Exp(Vec3(0, 0, 0)), Vec3(0, 0, 0));
  const SE3 b(SO3::Exp(Vec3(0, 1.0, 0)), Vec3(2, 0, 4));
  EXPECT_TRUE(Interpolate(a, b, 0.0).Matrix().isApprox(a.Matrix(), 1e-12));
  EXPECT_TRUE(Interpolate(a, b, 1.0).Matrix().isApprox(b.Matrix(), 1e-12));
  const SE3 mid = Interpolate(a, b, 0.5);
  EXPECT_NEAR(mid.Rotation().Log().y(), 0.5, 1e-12);
  EXPECT_TRUE(mid.Translation().isApprox(Vec3(1, 0, 2)));
}

}  // namespace
}  // namespace hsdslam::geometry
