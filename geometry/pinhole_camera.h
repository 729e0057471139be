// Pinhole camera with optional radial-tangential (OpenCV "plumb bob") distortion
// k1, k2, p1, p2, k3. Camera frame: x right, y down, z forward.
#pragma once

#include <array>
#include <optional>
#include <string>

#include <Eigen/Core>

namespace hsdslam::geometry {

using Vec2 = Eigen::Vector2d;

struct Distortion {
  double k1 = 0, k2 = 0, p1 = 0, p2 = 0, k3 = 0;
  bool IsZero() const { return k1 == 0 && k2 == 0 && p1 == 0 && p2 == 0 && k3 == 0; }
};

class PinholeCamera {
 public:
  PinholeCamera() = default;
  PinholeCamera(int width, int height, double fx, double fy, double cx, double cy,
                Distortion dist = {});

  int width() const { return width_; }
  int height() const { return height_; }
  double fx() const { return fx_; }
  double fy() const { return fy_; }
  double cx() const { return cx_; }
  double cy() const { return cy_; }
  const Distortion& distortion() const { return dist_; }
  Eigen::Matrix3d K() const;

  // Empty when the parameters are usable; otherwise why not.
  std::optional<std::string> Validate() const;

  // Normalised image plane <-> pixels (with distortion applied / removed).
  Vec2 Distort(const Vec2& xn) const;
  // Iterative inversion of Distort; exact for zero distortion.
  Vec2 Undistort(const Vec2& xd) const;
  // Jacobian of Distort with respect to the normalised point.
  Eigen::Matrix2d DistortJacobian(const Vec2& xn) const;

  // Projects a camera-frame point; nullopt behind the camera (z <= 0).
  std::optional<Vec2> Project(const Eigen::Vector3d& p_cam) const;
  // Jacobian of the projection (distortion included) with respect to p_cam; needs z > 0.
  Eigen::Matrix<double, 2, 3> ProjectJacobian(const Eigen::Vector3d& p_cam) const;
  // Back-projects pixel (u, v) at depth z (z is the camera-frame z, not the ray length).
  Eigen::Vector3d Unproject(const Vec2& uv, double z) const;

  bool InImage(const Vec2& uv, double border = 0.0) const {
    return uv.x() >= border && uv.y() >= border && uv.x() < width_ - border &&
           uv.y() < height_ - border;
  }

  // Same camera at another resolution (intrinsics scaled; distortion unchanged).
  PinholeCamera Scaled(double sx, double sy) const;

 private:
  int width_ = 0, height_ = 0;
  double fx_ = 0, fy_ = 0, cx_ = 0, cy_ = 0;
  Distortion dist_;
};

}  // namespace hsdslam::geometry
