// Similarity transforms p_a = s * R * p_b + t, for monocular alignment and loop correction.
#pragma once

#include "geometry/se3.h"

namespace hsdslam::geometry {

using Vec7 = Eigen::Matrix<double, 7, 1>;

class Sim3 {
 public:
  Sim3() = default;
  Sim3(const SO3& R, const Vec3& t, double scale);
  explicit Sim3(const SE3& T) : R_(T.Rotation()), t_(T.Translation()) {}

  // Tangent vector [rho; omega; sigma] with scale = exp(sigma).
  static Sim3 Exp(const Vec7& xi);
  Vec7 Log() const;

  Sim3 Inverse() const;
  Sim3 operator*(const Sim3& o) const;
  Vec3 operator*(const Vec3& p) const { return scale_ * (R_ * p) + t_; }

  const SO3& Rotation() const { return R_; }
  const Vec3& Translation() const { return t_; }
  double Scale() const { return scale_; }
  Mat4 Matrix() const;
  // Drops the scale (the rigid part with the translation as it is).
  SE3 ToSE3() const { return SE3(R_, t_); }

 private:
  SO3 R_;
  Vec3 t_ = Vec3::Zero();
  double scale_ = 1.0;
};

}  // namespace hsdslam::geometry
