#include "geometry/so3.h"

#include <cmath>

#include <Eigen/SVD>

namespace hsdslam::geometry {

namespace {
constexpr double kSmallAngle = 1e-8;
}

Mat3 Hat(const Vec3& v) {
  Mat3 m;
  m << 0, -v.z(), v.y(), v.z(), 0, -v.x(), -v.y(), v.x(), 0;
  return m;
}

SO3::SO3(const Eigen::Quaterniond& q) : q_(q.normalized()) {}

SO3::SO3(const Mat3& R) : q_(Eigen::Quaterniond(NearestRotation(R)).normalized()) {}

SO3 SO3::Exp(const Vec3& omega) {
  const double theta = omega.norm();
  const double half = 0.5 * theta;
  double imag_factor;
  double real;
  if (theta < kSmallAngle) {
    // Taylor expansion keeps the map smooth (and exactly the identity) near zero.
    const double theta2 = theta * theta;
    imag_factor = 0.5 - theta2 / 48.0;
    real = 1.0 - theta2 / 8.0;
  } else {
    imag_factor = std::sin(half) / theta;
    real = std::cos(half);
  }
  Eigen::Quaterniond q(real, imag_factor * omega.x(), imag_factor * omega.y(),
                       imag_factor * omega.z());
  return SO3(q);
}

Vec3 SO3::Log() const {
  // Choose the hemisphere with w >= 0 so that the angle lies in [0, pi].
  Eigen::Quaterniond q = q_;
  if (q.w() < 0) q.coeffs() = -q.coeffs();
  const Vec3 v = q.vec();
  const double n = v.norm();
  if (n < kSmallAngle) {
    return 2.0 * v / q.w();
  }
  const double theta = 2.0 * std::atan2(n, q.w());
  return theta / n * v;
}

Mat3 LeftJacobianSO3(const Vec3& omega) {
  const double theta = omega.norm();
  const Mat3 W = Hat(omega);
  if (theta < 1e-6) {
    return Mat3::Identity() + 0.5 * W + W * W / 6.0;
  }
  const double t2 = theta * theta;
  return Mat3::Identity() + (1.0 - std::cos(theta)) / t2 * W +
         (theta - std::sin(theta)) / (t2 * theta) * W * W;
}

Mat3 LeftJacobianInverseSO3(const Vec3& omega) {
  const double theta = omega.norm();
  const Mat3 W = Hat(omega);
  if (theta < 1e-6) {
    return Mat3::Identity() - 0.5 * W + W * W / 12.0;
  }
  const double half = 0.5 * theta;
  const double cot_half = std::cos(half) / std::sin(half);
  return Mat3::Identity() - 0.5 * W +
         (1.0 / (theta * theta) - cot_half / (2.0 * theta)) * W * W;
}

Mat3 NearestRotation(const Mat3& M) {
  Eigen::JacobiSVD<Mat3> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Mat3 S = Mat3::Identity();
  if ((svd.matrixU() * svd.matrixV().transpose()).determinant() < 0) S(2, 2) = -1;
  return svd.matrixU() * S * svd.matrixV().transpose();
}

bool IsRotation(const Mat3& M, double tol) {
  if (!M.allFinite()) return false;
  const double ortho = (M.transpose() * M - Mat3::Identity()).cwiseAbs().maxCoeff();
  return ortho < tol && std::abs(M.determinant() - 1.0) < tol;
}

}  // namespace hsdslam::geometry
