// Rigid-body transforms. A pose named T_a_b maps points from frame b to frame a: p_a = T_a_b * p_b.
#pragma once

#include <Eigen/Core>

#include "geometry/so3.h"

namespace hsdslam::geometry {

using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat4 = Eigen::Matrix4d;
using Mat34 = Eigen::Matrix<double, 3, 4>;

class SE3 {
 public:
  SE3() = default;
  SE3(const SO3& R, const Vec3& t) : R_(R), t_(t) {}
  // Rotation part projected onto SO(3).
  explicit SE3(const Mat4& T);
  static SE3 FromMatrix34(const Mat34& T);

  // Tangent vector xi = [rho; omega] (translation first), T = exp(hat(xi)).
  static SE3 Exp(const Vec6& xi);
  Vec6 Log() const;

  SE3 Inverse() const {
    const SO3 Rinv = R_.Inverse();
    return SE3(Rinv, -(Rinv * t_));
  }
  SE3 operator*(const SE3& o) const { return SE3(R_ * o.R_, R_ * o.t_ + t_); }
  Vec3 operator*(const Vec3& p) const { return R_ * p + t_; }

  const SO3& Rotation() const { return R_; }
  const Vec3& Translation() const { return t_; }
  Mat3 RotationMatrix() const { return R_.Matrix(); }
  Mat4 Matrix() const;
  Mat34 Matrix34() const { return Matrix().topRows<3>(); }

  // 6x6 adjoint: Exp(Adj * xi) = T * Exp(xi) * T^-1.
  Eigen::Matrix<double, 6, 6> Adjoint() const;

 private:
  SO3 R_;
  Vec3 t_ = Vec3::Zero();
};

// Geodesic interpolation: alpha = 0 gives a, alpha = 1 gives b (rotation slerp, linear translation).
SE3 Interpolate(const SE3& a, const SE3& b, double alpha);

}  // namespace hsdslam::geometry
