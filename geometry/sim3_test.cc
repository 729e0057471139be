#include "geometry/sim3.h"

#include <random>

#include <unsupported/Eigen/MatrixFunctions>
#include <gtest/gtest.h>

namespace hsdslam::geometry {
namespace {

Vec7 RandomXi(std::mt19937& rng, double sigma_scale) {
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Vec7 xi;
  for (int i = 0; i < 6; ++i) xi(i) = u(rng);
  xi(6) = sigma_scale * u(rng);
  return xi;
}

Mat4 Generator(const Vec7& xi) {
  Mat4 X = Mat4::Zero();
  X.topLeftCorner<3, 3>() = Hat(xi.segment<3>(3)) + xi(6) * Mat3::Identity();
  X.topRightCorner<3, 1>() = xi.head<3>();
  return X;
}

TEST(Sim3, ExpMatchesTheMatrixExponential) {
  std::mt19937 rng(11);
  for (int i = 0; i < 50; ++i) {
    const Vec7 xi = RandomXi(rng, 0.5);
    EXPECT_TRUE(Sim3::Exp(xi).Matrix().isApprox(Generator(xi).exp(), 1e-9)) << xi.transpose();
  }
  // Degenerate branches: no rotation, no scale, neither.
  for (Vec7 xi : {Vec7((Vec7() << 0.1, 0.2, 0.3, 0, 0, 0, 0.4).finished()),
                  Vec7((Vec7() << 0.1, 0.2, 0.3, 0.2, -0.1, 0.3, 0).finished()),
                  Vec7((Vec7() << 0.1, 0.2, 0.3, 0, 0, 0, 0).finished())}) {
    EXPECT_TRUE(Sim3::Exp(xi).Matrix().isApprox(Generator(xi).exp(), 1e-9)) << xi.transpose();
  }
}

TEST(Sim3, LogInvertsExp) {
  std::mt19937 rng(12);
  for (int i = 0; i < 100; ++i) {
    const Vec7 xi = RandomXi(rng, 0.7);
    EXPECT_TRUE(Sim3::Exp(xi).Log().isApprox(xi, 1e-8)) << xi.transpose();
  }
}

TEST(Sim3, ComposeInverseAndActOnPoints) {
  std::mt19937 rng(13);
  const Sim3 A = Sim3::Exp(RandomXi(rng, 0.5));
  const Sim3 B = Sim3::Exp(RandomXi(rng, 0.5));
  const Vec3 p(1, 2, 3);
  EXPECT_TRUE(((A * B) * p).isApprox(A * (B * p)));
  EXPECT_TRUE((A * A.Inverse()).Matrix().isApprox(Mat4::Identity(), 1e-12));
  EXPECT_NEAR((A * B).Scale(), A.Scale() * B.Scale(), 1e-12);
  EXPECT_THROW(Sim3(SO3(), Vec3::Zero(), 0.0), std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::geometry
