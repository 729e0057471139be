#include "geometry/sim3.h"

#include <cmath>
#include <stdexcept>

namespace hsdslam::geometry {

namespace {

// The matrix W with t = W * rho in exp([rho, omega, sigma]) (closed form of the series
// sum_k (sigma I + Hat(omega))^k / (k+1)!).
Mat3 Sim3V(const Vec3& omega, double sigma) {
  const double theta = omega.norm();
  const Mat3 W = Hat(omega);
  const Mat3 I = Mat3::Identity();
  const double s = std::exp(sigma);
  double A, B, C;
  if (std::abs(sigma) < 1e-8) {
    C = 1.0;
    if (theta < 1e-8) {
      A = 0.5;
      B = 1.0 / 6.0;
    } else {
      const double t2 = theta * theta;
      A = (1.0 - std::cos(theta)) / t2;
      B = (theta - std::sin(theta)) / (t2 * theta);
    }
  } else {
    C = (s - 1.0) / sigma;
    if (theta < 1e-8) {
      const double s2 = sigma * sigma;
      A = ((sigma - 1.0) * s + 1.0) / s2;
      B = (s * 0.5 * s2 + s - 1.0 - sigma * s) / (s2 * sigma);
    } else {
      const double a = s * std::sin(theta);
      const double b = s * std::cos(theta);
      const double t2 = theta * theta;
      const double c = t2 + sigma * sigma;
      A = (a * sigma + (1.0 - b) * theta) / (theta * c);
      B = (C - ((b - 1.0) * sigma + a * theta) / c) / t2;
    }
  }
  return A * W + B * W * W + C * I;
}

}  // namespace

Sim3::Sim3(const SO3& R, const Vec3& t, double scale) : R_(R), t_(t), scale_(scale) {
  if (!(scale > 0.0) || !std::isfinite(scale)) {
    throw std::invalid_argument("Sim3: scale must be positive and finite");
  }
}

Sim3 Sim3::Exp(const Vec7& xi) {
  const Vec3 rho = xi.head<3>();
  const Vec3 omega = xi.segment<3>(3);
  const double sigma = xi(6);
  return Sim3(SO3::Exp(omega), Sim3V(omega, sigma) * rho, std::exp(sigma));
}

Vec7 Sim3::Log() const {
  const Vec3 omega = R_.Log();
  const double sigma = std::log(scale_);
  Vec7 xi;
  xi.head<3>() = Sim3V(omega, sigma).lu().solve(t_);
  xi.segment<3>(3) = omega;
  xi(6) = sigma;
  return xi;
}

Sim3 Sim3::Inverse() const {
  const SO3 Rinv = R_.Inverse();
  const double sinv = 1.0 / scale_;
  return Sim3(Rinv, -sinv * (Rinv * t_), sinv);
}

Sim3 Sim3::operator*(const Sim3& o) const {
  return Sim3(R_ * o.R_, scale_ * (R_ * o.t_) + t_, scale_ * o.scale_);
}

Mat4 Sim3::Matrix() const {
  Mat4 M = Mat4::Identity();
  M.topLeftCorner<3, 3>() = scale_ * R_.Matrix();
  M.topRightCorner<3, 1>() = t_;
  return M;
}

}  // namespace hsdslam::geometry
