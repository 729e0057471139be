#include "sparse/reprojection.h"

namespace hsdslam::sparse {

bool ReprojectionResidual(const geometry::SE3& T_cam_world, const Eigen::Vector3d& p_world,
                          const Measurement& m, const Intrinsics& K, Eigen::Vector3d* residual,
                          Eigen::Matrix<double, 3, 6>* J_pose, Eigen::Matrix3d* J_point) {
  const Eigen::Vector3d p = T_cam_world * p_world;
  const double z = p.z();
  const bool valid = z > 1e-9;
  // Keep the residual finite behind the camera; the caller treats it as an outlier.
  const double zs = valid ? z : 1e-9;
  const double inv_z = 1.0 / zs, inv_z2 = inv_z * inv_z;
  const double u = K.fx * p.x() * inv_z + K.cx;
  const double v = K.fy * p.y() * inv_z + K.cy;
  residual->setZero();
  (*residual)(0) = (u - m.u) * m.inv_sigma;
  (*residual)(1) = (v - m.v) * m.inv_sigma;
  if (m.Stereo()) (*residual)(2) = (u - K.bf * inv_z - m.u_right) * m.inv_sigma;
  if (J_pose != nullptr || J_point != nullptr) {
    Eigen::Matrix3d dproj = Eigen::Matrix3d::Zero();  // d(u, v, uR) / d p_cam
    dproj(0, 0) = K.fx * inv_z;
    dproj(0, 2) = -K.fx * p.x() * inv_z2;
    dproj(1, 1) = K.fy * inv_z;
    dproj(1, 2) = -K.fy * p.y() * inv_z2;
    if (m.Stereo()) {
      dproj(2, 0) = dproj(0, 0);
      dproj(2, 2) = dproj(0, 2) + K.bf * inv_z2;
    }
    dproj *= m.inv_sigma;
    if (J_pose != nullptr) {
      // d p_cam / d delta for Exp(delta) * T: [I, -hat(p_cam)].
      Eigen::Matrix<double, 3, 6> dp;
      dp.leftCols<3>().setIdentity();
      dp.rightCols<3>() = -geometry::Hat(p);
      *J_pose = dproj * dp;
    }
    if (J_point != nullptr) *J_point = dproj * T_cam_world.RotationMatrix();
  }
  return valid;
}

PoseParams ToParams(const geometry::SE3& T) {
  const Eigen::Quaterniond& q = T.Rotation().Quaternion();
  const Eigen::Vector3d& t = T.Translation();
  return {t.x(), t.y(), t.z(), q.x(), q.y(), q.z(), q.w()};
}

geometry::SE3 FromParams(const double* x) {
  const Eigen::Quaterniond q(x[6], x[3], x[4], x[5]);
  return geometry::SE3(geometry::SO3(q.normalized()), Eigen::Vector3d(x[0], x[1], x[2]));
}

ceres::Problem::Options CallerOwnedProblemOptions() {
  ceres::Problem::Options o;
  o.cost_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  o.loss_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  o.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  o.disable_all_safety_checks = true;
  return o;
}

ceres::Solver::Options BundleAdjustmentSolverOptions(int max_iterations) {
  ceres::Solver::Options o;
  o.linear_solver_type = ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE)
                             ? ceres::SPARSE_SCHUR
                             : ceres::DENSE_SCHUR;
  o.max_num_iterations = max_iterations;
  o.num_threads = 1;
  o.logging_type = ceres::SILENT;
  return o;
}

bool SE3LeftManifold::Plus(const double* x, const double* delta, double* x_plus_delta) const {
  const geometry::Vec6 d = Eigen::Map<const geometry::Vec6>(delta);
  const PoseParams out = ToParams(geometry::SE3::Exp(d) * FromParams(x));
  std::copy(out.begin(), out.end(), x_plus_delta);
  return true;
}

bool SE3LeftManifold::PlusJacobian(const double* /*x*/, double* jacobian) const {
  Eigen::Map<Eigen::Matrix<double, 7, 6, Eigen::RowMajor>> J(jacobian);
  J.setZero();
  J.topRows<6>().setIdentity();
  return true;
}

bool SE3LeftManifold::Minus(const double* y, const double* x, double* y_minus_x) const {
  const geometry::Vec6 d = (FromParams(y) * FromParams(x).Inverse()).Log();
  Eigen::Map<geometry::Vec6> out(y_minus_x);
  out = d;
  return true;
}

bool SE3LeftManifold::MinusJacobian(const double* /*x*/, double* jacobian) const {
  Eigen::Map<Eigen::Matrix<double, 6, 7, Eigen::RowMajor>> J(jacobian);
  J.setZero();
  J.leftCols<6>().setIdentity();
  return true;
}

template <int kRows>
bool ReprojectionCost<kRows>::Evaluate(double const* const* parameters, double* residuals,
                                       double** jacobians) const {
  const geometry::SE3 T = FromParams(parameters[0]);
  const Eigen::Vector3d p(parameters[1][0], parameters[1][1], parameters[1][2]);
  Eigen::Vector3d r;
  Eigen::Matrix<double, 3, 6> Jp;
  Eigen::Matrix3d Jx;
  const bool want = jacobians != nullptr;
  // A point behind the camera has no projection: a failed evaluation makes the solver reject the
  // step that put it there (a clamped residual of ~1e11 px would outweigh everything else).
  if (!ReprojectionResidual(T, p, m_, K_, &r, want ? &Jp : nullptr, want ? &Jx : nullptr)) {
    return false;
  }
  for (int i = 0; i < kRows; ++i) residuals[i] = r(i);
  if (want && jacobians[0] != nullptr) {
    Eigen::Map<Eigen::Matrix<double, kRows, 7, Eigen::RowMajor>> J(jacobians[0]);
    J.setZero();
    J.template leftCols<6>() = Jp.topRows<kRows>();
  }
  if (want && jacobians[1] != nullptr) {
    Eigen::Map<Eigen::Matrix<double, kRows, 3, Eigen::RowMajor>> J(jacobians[1]);
    J = Jx.topRows<kRows>();
  }
  return true;
}

template <int kRows>
bool PoseOnlyReprojectionCost<kRows>::Evaluate(double const* const* parameters, double* residuals,
                                               double** jacobians) const {
  const geometry::SE3 T = FromParams(parameters[0]);
  Eigen::Vector3d r;
  Eigen::Matrix<double, 3, 6> Jp;
  const bool want = jacobians != nullptr && jacobians[0] != nullptr;
  if (!ReprojectionResidual(T, p_, m_, K_, &r, want ? &Jp : nullptr, nullptr)) return false;
  for (int i = 0; i < kRows; ++i) residuals[i] = r(i);
  if (want) {
    Eigen::Map<Eigen::Matrix<double, kRows, 7, Eigen::RowMajor>> J(jacobians[0]);
    J.setZero();
    J.template leftCols<6>() = Jp.topRows<kRows>();
  }
  return true;
}

template class ReprojectionCost<2>;
template class ReprojectionCost<3>;
template class PoseOnlyReprojectionCost<2>;
template class PoseOnlyReprojectionCost<3>;

}  // namespace hsdslam::sparse
