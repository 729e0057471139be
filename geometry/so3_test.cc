#include "geometry/so3.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

namespace hsdslam::geometry {
namespace {

Vec3 RandomVec(std::mt19937& rng, double scale) {
  std::uniform_real_distribution<double> u(-scale, scale);
  return {u(rng), u(rng), u(rng)};
}

TEST(SO3, ExpOfAxisAngleMatchesEigen) {
  const Vec3 axis = Vec3(1, 2, -0.5).normalized();
  const double angle = 0.7;
  const Mat3 expected = Eigen::AngleAxisd(angle, axis).toRotationMatrix();
  EXPECT_TRUE(SO3::Exp(angle * axis).Matrix().isApprox(expected, 1e-12));
}

TEST(SO3, LogInvertsExpIncludingNearZeroAndNearPi) {
  std::mt19937 rng(1);
  for (int i = 0; i < 200; ++i) {
    const Vec3 w = RandomVec(rng, 1.8);
    EXPECT_TRUE(SO3::Exp(w).Log().isApprox(w, 1e-10)) << w.transpose();
  }
  const Vec3 tiny(1e-10, -2e-10, 3e-10);
  EXPECT_TRUE(SO3::Exp(tiny).Log().isApprox(tiny, 1e-6));
  const Vec3 near_pi = (M_PI - 1e-6) * Vec3(0, 0, 1);
  EXPECT_NEAR(SO3::Exp(near_pi).Log().norm(), M_PI - 1e-6, 1e-9);
}

TEST(SO3, HatIsTheCrossProduct) {
  const Vec3 a(1, -2, 3), b(0.5, 4, -1);
  EXPECT_TRUE((Hat(a) * b).isApprox(a.cross(b)));
}

TEST(SO3, NearestRotationProjectsSlightlyNonOrthonormalMatrices) {
  Mat3 R = SO3::Exp(Vec3(0.3, -0.2, 0.1)).Matrix();
  Mat3 M = 0.9997 * R;  // determinant ~0.9991, like 7-Scenes poses
  EXPECT_FALSE(IsRotation(M, 1e-6));
  EXPECT_TRUE(IsRotation(M, 1e-2));
  EXPECT_TRUE(NearestRotation(M).isApprox(R, 1e-12));
  Mat3 reflection = Mat3::Identity();
  reflection(2, 2) = -1;
  EXPECT_FALSE(IsRotation(reflection, 1e-2));
  EXPECT_NEAR(NearestRotation(reflection).determinant(), 1.0, 1e-12);
}

// d/dw Exp(w) * p, numerically vs the left-Jacobian identity
// Exp(w + dw) ~= Exp(J_l(w) dw) Exp(w).
TEST(SO3, LeftJacobianMatchesNumericDerivative) {
  std::mt19937 rng(7);
  for (int trial = 0; trial < 20; ++trial) {
    const Vec3 w = RandomVec(rng, 1.5);
    const Mat3 Jl = LeftJacobianSO3(w);
    const double h = 1e-6;
    Mat3 numeric;
    for (int k = 0; k < 3; ++k) {
      Vec3 dw = Vec3::Zero();
      dw(k) = h;
      const Vec3 plus = (SO3::Exp(w + dw) * SO3::Exp(w).Inverse()).Log();
      const Vec3 minus = (SO3::Exp(w - dw) * SO3::Exp(w).Inverse()).Log();
      numeric.col(k) = (plus - minus) / (2 * h);
    }
    EXPECT_TRUE(numeric.isApprox(Jl, 1e-6)) << numeric << "\nvs\n" << Jl;
    EXPECT_TRUE((LeftJacobianInverseSO3(w) * Jl).isApprox(Mat3::Identity(), 1e-10));
  }
}

}  // namespace
}  // namespace hsdslam::geometry
