#include "geometry/pinhole_camera.h"

#include <gtest/gtest.h>

namespace hsdslam::geometry {
namespace {

// TUM fr1 intrinsics and distortion: a strongly distorted real lens.
PinholeCamera Fr1() {
  return PinholeCamera(640, 480, 517.306, 516.469, 318.643, 255.314,
                       Distortion{0.2624, -0.9531, -0.0054, 0.0026, 1.1633});
}

TEST(PinholeCamera, ProjectsKnownPoint) {
  const PinholeCamera cam(1241, 376, 718.856, 718.856, 607.1928, 185.2157);
  const auto uv = cam.Project(Eigen::Vector3d(1.0, -0.5, 10.0));
  ASSERT_TRUE(uv.has_value());
  EXPECT_NEAR(uv->x(), 607.1928 + 71.8856, 1e-9);
  EXPECT_NEAR(uv->y(), 185.2157 - 35.9428, 1e-9);
  EXPECT_FALSE(cam.Project(Eigen::Vector3d(0, 0, -1)).has_value());
  EXPECT_FALSE(cam.Validate().has_value());
  EXPECT_TRUE(PinholeCamera(0, 10, 1, 1, 0, 0).Validate().has_value());
}

TEST(PinholeCamera, UnprojectInvertsProjectWithDistortion) {
  const PinholeCamera cam = Fr1();
  for (double x : {-0.5, -0.1, 0.0, 0.3, 0.55}) {
    for (double y : {-0.4, 0.0, 0.2, 0.45}) {
      const Eigen::Vector3d p(x * 2.0, y * 2.0, 2.0);
      const Vec2 uv = *cam.Project(p);
      EXPECT_TRUE(cam.Unproject(uv, 2.0).isApprox(p, 1e-9)) << x << " " << y;
    }
  }
}

TEST(PinholeCamera, ProjectionJacobianMatchesNumericDerivative) {
  for (const PinholeCamera& cam : {Fr1(), PinholeCamera(640, 480, 500, 510, 320, 240)}) {
    const Eigen::Vector3d p(0.4, -0.3, 1.7);
    const Eigen::Matrix<double, 2, 3> J = cam.ProjectJacobian(p);
    const double h = 1e-6;
    for (int k = 0; k < 3; ++k) {
      Eigen::Vector3d d = Eigen::Vector3d::Zero();
      d(k) = h;
      const Vec2 numeric = (*cam.Project(p + d) - *cam.Project(p - d)) / (2 * h);
      EXPECT_TRUE(numeric.isApprox(J.col(k), 1e-6)) << numeric.transpose() << " vs "
                                                     << J.col(k).transpose();
    }
  }
}

TEST(PinholeCamera, DistortionJacobianMatchesNumericDerivative) {
  const PinholeCamera cam = Fr1();
  const Vec2 x(0.31, -0.22);
  const Eigen::Matrix2d J = cam.DistortJacobian(x);
  const double h = 1e-7;
  for (int k = 0; k < 2; ++k) {
    Vec2 d = Vec2::Zero();
    d(k) = h;
    const Vec2 numeric = (cam.Distort(x + d) - cam.Distort(x - d)) / (2 * h);
    EXPECT_TRUE(numeric.isApprox(J.col(k), 1e-6));
  }
}

TEST(PinholeCamera, ScaledKeepsPixelCentres) {
  const PinholeCamera cam(640, 480, 500, 500, 319.5, 239.5);
  const PinholeCamera half = cam.Scaled(0.5, 0.5);
  EXPECT_EQ(half.width(), 320);
  EXPECT_EQ(half.height(), 240);
  EXPECT_DOUBLE_EQ(half.fx(), 250);
  EXPECT_DOUBLE_EQ(half.cx(), 159.5);  // the image centre stays the centre
}

}  // namespace
}  // namespace hsdslam::geometry
