#include "sparse/pose_graph.h"

#include <ceres/autodiff_cost_function.h>
#include <ceres/ceres.h>
#include <ceres/manifold.h>
#include <ceres/rotation.h>

#include <Eigen/Geometry>
#include <array>
#include <cmath>
#include <stdexcept>
#include <string>

namespace hsdslam::sparse {
namespace {

// Parameter blocks per vertex: a unit quaternion (Eigen order x y z w) and a translation.
struct Vertex {
  std::array<double, 4> q;
  std::array<double, 3> t;
};

struct RelativePoseCost {
  RelativePoseCost(const geometry::SE3& T_j_i, double sqrt_weight)
      : q_ij(T_j_i.Inverse().Rotation().Quaternion()),
        t_ij(T_j_i.Inverse().Translation()),
        w(sqrt_weight) {}

  // E = T_i_j(meas) * T_jw * T_iw^-1; residual = [translation of E; 2 * vec(q_E)] (small-angle
  // Log, the quaternion's sign chosen so that w >= 0).
  template <typename T>
  bool operator()(const T* qi, const T* ti, const T* qj, const T* tj, T* r) const {
    using Quat = Eigen::Quaternion<T>;
    using Vec = Eigen::Matrix<T, 3, 1>;
    const Eigen::Map<const Quat> q_iw(qi), q_jw(qj);
    const Eigen::Map<const Vec> t_iw(ti), t_jw(tj);
    const Quat q_wi = q_iw.conjugate();
    const Vec t_wi = -(q_wi * t_iw);
    const Quat q_ji = q_jw * q_wi;
    const Vec t_ji = q_jw * t_wi + t_jw;
    const Quat q_m = q_ij.template cast<T>();
    const Vec t_m = t_ij.template cast<T>();
    Quat q_e = q_m * q_ji;
    const Vec t_e = q_m * t_ji + t_m;
    if (q_e.w() < T(0)) q_e.coeffs() = -q_e.coeffs();
    for (int k = 0; k < 3; ++k) {
      r[k] = T(w) * t_e[k];
      r[3 + k] = T(2.0 * w) * q_e.vec()[k];
    }
    return true;
  }

  Eigen::Quaterniond q_ij;
  Eigen::Vector3d t_ij;
  double w;
};

}  // namespace

void PoseGraphOptions::Check() const {
  if (iterations < 1) throw std::invalid_argument("pose graph: iterations must be >= 1");
}

PoseGraphStats OptimizePoseGraph(std::map<uint64_t, geometry::SE3>* T_cam_world,
                                 const std::vector<PoseGraphEdge>& edges,
                                 const std::vector<uint64_t>& fixed, const PoseGraphOptions& o) {
  o.Check();
  std::map<uint64_t, Vertex> vertices;
  for (const auto& [id, T] : *T_cam_world) {
    const Eigen::Quaterniond& q = T.Rotation().Quaternion();
    vertices[id] = {{q.x(), q.y(), q.z(), q.w()},
                    {T.Translation().x(), T.Translation().y(), T.Translation().z()}};
  }
  ceres::Problem::Options po;
  po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
  ceres::Problem problem(po);
  ceres::EigenQuaternionManifold quaternion_manifold;
  PoseGraphStats stats;
  for (const PoseGraphEdge& e : edges) {
    auto vi = vertices.find(e.i), vj = vertices.find(e.j);
    if (vi == vertices.end() || vj == vertices.end()) {
      throw std::invalid_argument("pose graph: an edge names an unknown vertex (" +
                                  std::to_string(e.i) + ", " + std::to_string(e.j) + ")");
    }
    if (e.i == e.j || !(e.weight > 0)) continue;
    auto* cost = new ceres::AutoDiffCostFunction<RelativePoseCost, 6, 4, 3, 4, 3>(
        new RelativePoseCost(e.T_j_i, std::sqrt(e.weight)));
    problem.AddResidualBlock(cost, nullptr, vi->second.q.data(), vi->second.t.data(),
                             vj->second.q.data(), vj->second.t.data());
    ++stats.edges;
  }
  if (stats.edges == 0) return stats;
  for (auto& [id, v] : vertices) {
    if (!problem.HasParameterBlock(v.q.data())) continue;
    problem.SetManifold(v.q.data(), &quaternion_manifold);
  }
  for (uint64_t id : fixed) {
    auto it = vertices.find(id);
    if (it == vertices.end() || !problem.HasParameterBlock(it->second.q.data())) continue;
    problem.SetParameterBlockConstant(it->second.q.data());
    problem.SetParameterBlockConstant(it->second.t.data());
  }
  ceres::Solver::Options so;
  so.max_num_iterations = o.iterations;
  if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE)) {
    so.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
  } else if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::EIGEN_SPARSE)) {
    so.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    so.sparse_linear_algebra_library_type = ceres::EIGEN_SPARSE;
  } else {
    so.linear_solver_type = ceres::DENSE_QR;
  }
  so.num_threads = 1;
  so.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  ceres::Solve(so, &problem, &summary);
  stats.initial_cost = summary.initial_cost;
  stats.final_cost = summary.final_cost;
  stats.iterations = static_cast<int>(summary.iterations.size());
  for (auto& [id, v] : vertices) {
    const Eigen::Quaterniond q(v.q[3], v.q[0], v.q[1], v.q[2]);
    (*T_cam_world)[id] =
        geometry::SE3(geometry::SO3(q.normalized()), Eigen::Vector3d(v.t[0], v.t[1], v.t[2]));
  }
  return stats;
}

}  // namespace hsdslam::sparse
