// The reprojection residual of ORB-SLAM's edges with hand-derived Jacobians, and the Ceres pieces
// built on it (kept out of optimizer.h so that only optimizer.cc and its test see Ceres).
#pragma once

#include <ceres/iteration_callback.h>
#include <ceres/manifold.h>
#include <ceres/ordered_groups.h>
#include <ceres/problem.h>
#include <ceres/sized_cost_function.h>
#include <ceres/solver.h>

#include <Eigen/Core>
#include <array>
#include <atomic>
#include <memory>

#include "geometry/se3.h"

namespace hsdslam::sparse {

struct Intrinsics {
  double fx = 0, fy = 0, cx = 0, cy = 0, bf = 0;
};

// One measurement of a point: undistorted pixel, virtual right coordinate (< 0: monocular), and the
// whitening factor 1 / sigma of its octave.
struct Measurement {
  double u = 0, v = 0, u_right = -1;
  double inv_sigma = 1;
  bool Stereo() const { return u_right >= 0; }
};

// Whitened residual (projection - measurement), 2 rows (mono) or 3 (u, v, uR). The pose Jacobian is
// with respect to a left perturbation T_cam_world <- Exp(delta) * T_cam_world, delta = [rho;
// omega]. Returns false when the point is not in front of the camera.
bool ReprojectionResidual(const geometry::SE3& T_cam_world, const Eigen::Vector3d& p_world,
                          const Measurement& m, const Intrinsics& K, Eigen::Vector3d* residual,
                          Eigen::Matrix<double, 3, 6>* J_pose, Eigen::Matrix3d* J_point);

// Pose parameter block: [tx ty tz qx qy qz qw] of T_cam_world.
using PoseParams = std::array<double, 7>;
PoseParams ToParams(const geometry::SE3& T);
geometry::SE3 FromParams(const double* x);

// Tangent space of the pose block: Plus(x, delta) = Exp(delta) * T(x). The cost functions give
// their Jacobian in the first 6 ambient columns, so the "plus Jacobian" is [I6; 0].
class SE3LeftManifold : public ceres::Manifold {
 public:
  int AmbientSize() const override { return 7; }
  int TangentSize() const override { return 6; }
  bool Plus(const double* x, const double* delta, double* x_plus_delta) const override;
  bool PlusJacobian(const double* x, double* jacobian) const override;
  bool Minus(const double* y, const double* x, double* y_minus_x) const override;
  bool MinusJacobian(const double* x, double* jacobian) const override;
};

// Residual blocks of local BA: (pose, point). Evaluate fails for a point behind the camera, so a
// problem may only hold blocks whose point is in front at the start (the solver then rejects any
// step that would move one behind).
template <int kRows>
class ReprojectionCost : public ceres::SizedCostFunction<kRows, 7, 3> {
 public:
  ReprojectionCost(const Measurement& m, const Intrinsics& K) : m_(m), K_(K) {}
  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override;

 private:
  Measurement m_;
  Intrinsics K_;
};

// Residual blocks of motion-only BA: the point is a constant.
template <int kRows>
class PoseOnlyReprojectionCost : public ceres::SizedCostFunction<kRows, 7> {
 public:
  PoseOnlyReprojectionCost(const Measurement& m, const Intrinsics& K, const Eigen::Vector3d& p)
      : m_(m), K_(K), p_(p) {}
  bool Evaluate(double const* const* parameters, double* residuals,
                double** jacobians) const override;

 private:
  Measurement m_;
  Intrinsics K_;
  Eigen::Vector3d p_;
};

// Points eliminated first. Given, it spares Ceres its independent-set search on every solve. Only
// the blocks in `problem`: a point whose every observation was left out is not (Ceres refuses an
// ordering that names a block it does not have).
template <class Points, class Poses>
std::shared_ptr<ceres::ParameterBlockOrdering> PointsFirstOrdering(const ceres::Problem& problem,
                                                                   Points& points, Poses& poses) {
  auto ordering = std::make_shared<ceres::ParameterBlockOrdering>();
  for (auto& x : points) {
    if (problem.HasParameterBlock(x.data())) ordering->AddElementToGroup(x.data(), 0);
  }
  for (auto& x : poses) {
    if (problem.HasParameterBlock(x.data())) ordering->AddElementToGroup(x.data(), 1);
  }
  return ordering;
}

// Set-up shared by local and global BA. Costs, losses and the manifold are owned by the caller's
// unique_ptrs; the caller adds every block once (Ceres' safety checks are off).
ceres::Problem::Options CallerOwnedProblemOptions();
// Schur complement (sparse when SuiteSparse is there), one thread: the result must not depend on
// the thread count.
ceres::Solver::Options BundleAdjustmentSolverOptions(int max_iterations);

// Stops a solve once *abort becomes true (null: never).
class AbortCallback : public ceres::IterationCallback {
 public:
  explicit AbortCallback(const std::atomic<bool>* abort) : abort_(abort) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary&) override {
    return abort_ != nullptr && abort_->load() ? ceres::SOLVER_ABORT : ceres::SOLVER_CONTINUE;
  }

 private:
  const std::atomic<bool>* abort_;
};

extern template class ReprojectionCost<2>;
extern template class ReprojectionCost<3>;
extern template class PoseOnlyReprojectionCost<2>;
extern template class PoseOnlyReprojectionCost<3>;

}  // namespace hsdslam::sparse
