#include "geometry/se3.h"

namespace hsdslam::geometry {

SE3::SE3(const Mat4& T) : R_(Mat3(T.topLeftCorner<3, 3>())), t_(T.topRightCorner<3, 1>()) {}

SE3 SE3::FromMatrix34(const Mat34& T) {
  Mat4 M = Mat4::Identity();
  M.topRows<3>() = T;
  return SE3(M);
}

SE3 SE3::Exp(const Vec6& xi) {
  const Vec3 rho = xi.head<3>();
  const Vec3 omega = xi.tail<3>();
  return SE3(SO3::Exp(omega), LeftJacobianSO3(omega) * rho);
}

Vec6 SE3::Log() const {
  const Vec3 omega = R_.Log();
  Vec6 xi;
  xi.head<3>() = LeftJacobianInverseSO3(omega) * t_;
  xi.tail<3>() = omega;
  return xi;
}

Mat4 SE3::Matrix() const {
  Mat4 M = Mat4::Identity();
  M.topLeftCorner<3, 3>() = R_.Matrix();
  M.topRightCorner<3, 1>() = t_;
  return M;
}

Eigen::Matrix<double, 6, 6> SE3::Adjoint() const {
  Eigen::Matrix<double, 6, 6> A = Eigen::Matrix<double, 6, 6>::Zero();
  const Mat3 R = R_.Matrix();
  A.topLeftCorner<3, 3>() = R;
  A.topRightCorner<3, 3>() = Hat(t_) * R;
  A.bottomRightCorner<3, 3>() = R;
  return A;
}

SE3 Interpolate(const SE3& a, const SE3& b, double alpha) {
  const Eigen::Quaterniond q = a.Rotation().Quaternion().slerp(alpha, b.Rotation().Quaternion());
  const Vec3 t = (1.0 - alpha) * a.Translation() + alpha * b.Translation();
  return SE3(SO3(q), t);
}

}  // namespace hsdslam::geometry
