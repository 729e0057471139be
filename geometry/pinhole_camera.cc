#include "geometry/pinhole_camera.h"

#include <cmath>

#include <Eigen/LU>

namespace hsdslam::geometry {

PinholeCamera::PinholeCamera(int width, int height, double fx, double fy, double cx, double cy,
                             Distortion dist)
    : width_(width), height_(height), fx_(fx), fy_(fy), cx_(cx), cy_(cy), dist_(dist) {}

Eigen::Matrix3d PinholeCamera::K() const {
  Eigen::Matrix3d K;
  K << fx_, 0, cx_, 0, fy_, cy_, 0, 0, 1;
  return K;
}

std::optional<std::string> PinholeCamera::Validate() const {
  if (width_ <= 0 || height_ <= 0) return "image size must be positive";
  if (!(fx_ > 0) || !(fy_ > 0) || !std::isfinite(fx_) || !std::isfinite(fy_)) {
    return "focal lengths must be positive and finite";
  }
  if (!std::isfinite(cx_) || !std::isfinite(cy_)) return "principal point must be finite";
  for (double d : {dist_.k1, dist_.k2, dist_.p1, dist_.p2, dist_.k3}) {
    if (!std::isfinite(d)) return "distortion coefficients must be finite";
  }
  return std::nullopt;
}

Vec2 PinholeCamera::Distort(const Vec2& xn) const {
  if (dist_.IsZero()) return xn;
  const double x = xn.x(), y = xn.y();
  const double r2 = x * x + y * y;
  const double radial = 1 + r2 * (dist_.k1 + r2 * (dist_.k2 + r2 * dist_.k3));
  const double dx = 2 * dist_.p1 * x * y + dist_.p2 * (r2 + 2 * x * x);
  const double dy = dist_.p1 * (r2 + 2 * y * y) + 2 * dist_.p2 * x * y;
  return {x * radial + dx, y * radial + dy};
}

Eigen::Matrix2d PinholeCamera::DistortJacobian(const Vec2& xn) const {
  if (dist_.IsZero()) return Eigen::Matrix2d::Identity();
  const double x = xn.x(), y = xn.y();
  const double r2 = x * x + y * y;
  const double radial = 1 + r2 * (dist_.k1 + r2 * (dist_.k2 + r2 * dist_.k3));
  // d(radial)/d(r2)
  const double dradial = dist_.k1 + r2 * (2 * dist_.k2 + 3 * r2 * dist_.k3);
  Eigen::Matrix2d J;
  J(0, 0) = radial + x * dradial * 2 * x + 2 * dist_.p1 * y + dist_.p2 * 6 * x;
  J(0, 1) = x * dradial * 2 * y + 2 * dist_.p1 * x + dist_.p2 * 2 * y;
  J(1, 0) = y * dradial * 2 * x + dist_.p1 * 2 * x + 2 * dist_.p2 * y;
  J(1, 1) = radial + y * dradial * 2 * y + dist_.p1 * 6 * y + 2 * dist_.p2 * x;
  return J;
}

Vec2 PinholeCamera::Undistort(const Vec2& xd) const {
  if (dist_.IsZero()) return xd;
  // Gauss-Newton on Distort(x) = xd, started at xd; converges in a few steps for real lenses.
  Vec2 x = xd;
  for (int it = 0; it < 20; ++it) {
    const Vec2 err = Distort(x) - xd;
    if (err.squaredNorm() < 1e-24) break;
    x -= DistortJacobian(x).lu().solve(err);
  }
  return x;
}

std::optional<Vec2> PinholeCamera::Project(const Eigen::Vector3d& p) const {
  if (!(p.z() > 0)) return std::nullopt;
  const Vec2 xd = Distort(Vec2(p.x() / p.z(), p.y() / p.z()));
  return Vec2(fx_ * xd.x() + cx_, fy_ * xd.y() + cy_);
}

Eigen::Matrix<double, 2, 3> PinholeCamera::ProjectJacobian(const Eigen::Vector3d& p) const {
  const double iz = 1.0 / p.z();
  const Vec2 xn(p.x() * iz, p.y() * iz);
  Eigen::Matrix<double, 2, 3> dxn;
  dxn << iz, 0, -p.x() * iz * iz, 0, iz, -p.y() * iz * iz;
  Eigen::Matrix2d F = Eigen::Matrix2d::Zero();
  F(0, 0) = fx_;
  F(1, 1) = fy_;
  return F * DistortJacobian(xn) * dxn;
}

Eigen::Vector3d PinholeCamera::Unproject(const Vec2& uv, double z) const {
  const Vec2 xn = Undistort(Vec2((uv.x() - cx_) / fx_, (uv.y() - cy_) / fy_));
  return {xn.x() * z, xn.y() * z, z};
}

PinholeCamera PinholeCamera::Scaled(double sx, double sy) const {
  // Pixel centres: u' + 0.5 = sx (u + 0.5).
  return PinholeCamera(static_cast<int>(std::lround(width_ * sx)),
                       static_cast<int>(std::lround(height_ * sy)), fx_ * sx, fy_ * sy,
                       (cx_ + 0.5) * sx - 0.5, (cy_ + 0.5) * sy - 0.5, dist_);
}

}  // namespace hsdslam::geometry
