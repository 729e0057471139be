// Rotations as unit quaternions, with the exponential and logarithm maps of SO(3).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace hsdslam::geometry {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

// Skew-symmetric matrix: Hat(a) * b == a.cross(b).
Mat3 Hat(const Vec3& v);

class SO3 {
 public:
  SO3() = default;
  explicit SO3(const Eigen::Quaterniond& q);
  // Projects a nearly orthonormal matrix onto SO(3).
  explicit SO3(const Mat3& R);

  static SO3 Exp(const Vec3& omega);
  // Takes a quaternion that is already unit length as it is, bit for bit (a saved map reloads
  // exactly); the caller checks the norm.
  static SO3 FromUnitQuaternion(const Eigen::Quaterniond& q) {
    SO3 r;
    r.q_ = q;
    return r;
  }
  Vec3 Log() const;

  SO3 Inverse() const { return SO3(q_.conjugate()); }
  SO3 operator*(const SO3& other) const { return SO3(q_ * other.q_); }
  Vec3 operator*(const Vec3& p) const { return q_ * p; }

  Mat3 Matrix() const { return q_.toRotationMatrix(); }
  const Eigen::Quaterniond& Quaternion() const { return q_; }
  double AngleRad() const { return Log().norm(); }

 private:
  Eigen::Quaterniond q_ = Eigen::Quaterniond::Identity();
};

// Left Jacobian of SO(3) and its inverse (used by the SE(3) exp/log).
Mat3 LeftJacobianSO3(const Vec3& omega);
Mat3 LeftJacobianInverseSO3(const Vec3& omega);

// Nearest rotation in the Frobenius sense (SVD), for slightly non-orthonormal input.
Mat3 NearestRotation(const Mat3& M);

// True when M is a rotation up to tol: |M^T M - I| and |det(M) - 1| both below tol.
bool IsRotation(const Mat3& M, double tol);

}  // namespace hsdslam::geometry
