#include "dense/deformation_graph.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <numeric>
#include <stdexcept>
#include <utility>

#include <Eigen/Dense>
#include <ceres/ceres.h>

namespace hsdslam::dense {
namespace {

constexpr int kNodeParams = 12;  // R row-major (9), t (3)
using NodeParams = std::array<double, kNodeParams>;

void Require(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument("DeformationGraphOptions: " + what);
}

bool FiniteNonNegative(double v) { return std::isfinite(v) && v >= 0.0; }

// E_rot of one node: the 3 column dot products and the 3 (|column|^2 - 1).
struct RotationCost {
  explicit RotationCost(double sqrt_w) : sqrt_w_(sqrt_w) {}
  template <typename T>
  bool operator()(const T* const p, T* r) const {
    // Row-major R: column c is (p[c], p[3 + c], p[6 + c]).
    auto dot = [&](int a, int b) {
      return p[a] * p[b] + p[3 + a] * p[3 + b] + p[6 + a] * p[6 + b];
    };
    r[0] = T(sqrt_w_) * dot(0, 1);
    r[1] = T(sqrt_w_) * dot(0, 2);
    r[2] = T(sqrt_w_) * dot(1, 2);
    r[3] = T(sqrt_w_) * (dot(0, 0) - T(1.0));
    r[4] = T(sqrt_w_) * (dot(1, 1) - T(1.0));
    r[5] = T(sqrt_w_) * (dot(2, 2) - T(1.0));
    return true;
  }
  double sqrt_w_;
};

// E_reg of one directed edge j -> k: node j's map should carry g_k to where node k puts it.
struct RegularisationCost {
  RegularisationCost(const Eigen::Vector3d& g_j, const Eigen::Vector3d& g_k, double sqrt_w)
      : g_j_(g_j), d_(g_k - g_j), sqrt_w_(sqrt_w) {}
  template <typename T>
  bool operator()(const T* const pj, const T* const pk, T* r) const {
    for (int i = 0; i < 3; ++i) {
      const T rotated = pj[3 * i] * d_[0] + pj[3 * i + 1] * d_[1] + pj[3 * i + 2] * d_[2];
      // R_j d + g_j + t_j - (g_k + t_k) with g_k = g_j + d.
      r[i] = T(sqrt_w_) * (rotated + pj[9 + i] - (T(d_[i]) + pk[9 + i]));
    }
    return true;
  }
  Eigen::Vector3d g_j_, d_;
  double sqrt_w_;
};

// One constraint over its distinct nodes: sqrt(w) (sum_j a_j phi_j(s) - sum_j b_j phi_j(t) - q),
// where a/b are the influence weights of each end (b empty and q = target for point constraints).
struct ConstraintCost {
  std::vector<Eigen::Vector3d> g;  // per parameter block
  std::vector<double> wa, wb;      // weight of the block in each end
  Eigen::Vector3d a = Eigen::Vector3d::Zero(), b = Eigen::Vector3d::Zero();
  Eigen::Vector3d q = Eigen::Vector3d::Zero();
  double sqrt_w = 1.0;

  template <typename T>
  bool operator()(T const* const* p, T* r) const {
    T acc[3] = {T(-q[0]), T(-q[1]), T(-q[2])};
    for (size_t n = 0; n < g.size(); ++n) {
      const T* x = p[n];
      const Eigen::Vector3d da = a - g[n], db = b - g[n];
      for (int i = 0; i < 3; ++i) {
        if (wa[n] != 0.0) {
          acc[i] += T(wa[n]) * (x[3 * i] * da[0] + x[3 * i + 1] * da[1] + x[3 * i + 2] * da[2] +
                                T(g[n][i]) + x[9 + i]);
        }
        if (wb[n] != 0.0) {
          acc[i] -= T(wb[n]) * (x[3 * i] * db[0] + x[3 * i + 1] * db[1] + x[3 * i + 2] * db[2] +
                                T(g[n][i]) + x[9 + i]);
        }
      }
    }
    for (int i = 0; i < 3; ++i) r[i] = T(sqrt_w) * acc[i];
    return true;
  }
};

NodeParams ToParams(const DeformationNode& n) {
  NodeParams p;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) p[3 * r + c] = n.R(r, c);
    p[9 + r] = n.t[r];
  }
  return p;
}

void FromParams(const NodeParams& p, DeformationNode& n) {
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) n.R(r, c) = p[3 * r + c];
    n.t[r] = p[9 + r];
  }
}

}  // namespace

void DeformationGraphOptions::Check() const {
  Require(k >= 2 && k <= kMaxGraphNeighbours && k % 2 == 0,
          "k must be even and in [2, " + std::to_string(kMaxGraphNeighbours) + "], got " +
              std::to_string(k));
  Require(node_every_n_surfels >= 1, "node_every_n_surfels must be >= 1");
  Require(max_nodes >= k + 1, "max_nodes must be >= k + 1");
  Require(candidate_window >= k + 1, "candidate_window must be >= k + 1 (d_max is the (k+1)th)");
  Require(FiniteNonNegative(w_rot) && FiniteNonNegative(w_reg),
          "w_rot and w_reg must be finite and >= 0");
  Require(std::isfinite(w_con) && w_con > 0.0, "w_con must be finite and > 0");
  Require(max_iterations >= 1, "max_iterations must be >= 1");
  Require(num_threads >= 1, "num_threads must be >= 1");
  Require(FiniteNonNegative(max_relative_error_after) && max_relative_error_after < 1.0,
          "max_relative_error_after must be in [0, 1)");
  Require(FiniteNonNegative(min_mean_error_before) && FiniteNonNegative(max_mean_error_after) &&
              FiniteNonNegative(max_total_cost_after),
          "acceptance thresholds must be finite and >= 0");
}

DeformationConstraint DeformationConstraint::Point(const Eigen::Vector3d& source,
                                                   int32_t source_time,
                                                   const Eigen::Vector3d& target) {
  DeformationConstraint c;
  c.type = Type::kPoint;
  c.source = source;
  c.source_time = source_time;
  c.target = target;
  c.target_time = source_time;
  return c;
}

DeformationConstraint DeformationConstraint::Pin(const Eigen::Vector3d& point, int32_t time) {
  DeformationConstraint c = Point(point, time, point);
  c.type = Type::kPin;
  return c;
}

DeformationConstraint DeformationConstraint::Relative(const Eigen::Vector3d& a, int32_t a_time,
                                                      const Eigen::Vector3d& b, int32_t b_time) {
  DeformationConstraint c;
  c.type = Type::kRelative;
  c.source = a;
  c.source_time = a_time;
  c.target = b;
  c.target_time = b_time;
  return c;
}

DeformationGraph::DeformationGraph(DeformationGraphOptions options) : options_(options) {
  options_.Check();
}

void DeformationGraph::SampleFromMap(const SurfelMap& map) {
  const size_t min_nodes = static_cast<size_t>(options_.k) + 1;
  if (map.size() < min_nodes) {
    throw std::invalid_argument("DeformationGraph::SampleFromMap: the map has " +
                                std::to_string(map.size()) + " surfels, need at least " +
                                std::to_string(min_nodes));
  }
  std::vector<std::pair<int32_t, Eigen::Vector3d>> samples;
  samples.reserve(map.size());
  map.ForEach([&](const Surfel& s) { samples.emplace_back(s.t0, s.position.cast<double>()); });
  // Stable: equal times keep the map's (deterministic) storage order.
  std::stable_sort(samples.begin(), samples.end(),
                   [](const auto& a, const auto& b) { return a.first < b.first; });
  const size_t n = samples.size();
  size_t stride = static_cast<size_t>(options_.node_every_n_surfels);
  if (n / stride < min_nodes) stride = std::max<size_t>(1, n / min_nodes);
  const size_t max_nodes = static_cast<size_t>(options_.max_nodes);
  if ((n + stride - 1) / stride > max_nodes) stride = (n + max_nodes - 1) / max_nodes;
  std::vector<Eigen::Vector3d> positions;
  std::vector<int32_t> times;
  for (size_t i = 0; i < n && positions.size() < max_nodes; i += stride) {
    positions.push_back(samples[i].second);
    times.push_back(samples[i].first);
  }
  SetNodes(positions, times);
}

void DeformationGraph::SetNodes(const std::vector<Eigen::Vector3d>& positions,
                                const std::vector<int32_t>& times) {
  if (positions.size() != times.size()) {
    throw std::invalid_argument("DeformationGraph::SetNodes: " + std::to_string(positions.size()) +
                                " positions but " + std::to_string(times.size()) + " times");
  }
  if (positions.size() < static_cast<size_t>(options_.k) + 1) {
    throw std::invalid_argument("DeformationGraph::SetNodes: need at least k + 1 = " +
                                std::to_string(options_.k + 1) + " nodes, got " +
                                std::to_string(positions.size()));
  }
  std::vector<size_t> order(positions.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(),
                   [&](size_t a, size_t b) { return times[a] < times[b]; });
  nodes_.clear();
  nodes_.reserve(order.size());
  for (size_t i : order) {
    if (!positions[i].allFinite()) {
      throw std::invalid_argument("DeformationGraph::SetNodes: node " + std::to_string(i) +
                                  " has a non-finite position");
    }
    DeformationNode node;
    node.g = positions[i];
    node.time = times[i];
    nodes_.push_back(node);
  }
  BuildConnectivity();
  Reset();
}

void DeformationGraph::BuildConnectivity() {
  const int n = static_cast<int>(nodes_.size());
  const int k = options_.k, half = k / 2;
  neighbours_.assign(n, {});
  for (int i = 0; i < n; ++i) {
    int lo = i - half, hi = i + half;  // inclusive window around i
    if (i < half) {
      lo = 0;
      hi = k;
    } else if (i >= n - half) {
      lo = n - k - 1;
      hi = n - 1;
    }
    for (int j = lo; j <= hi; ++j) {
      if (j != i) neighbours_[i].push_back(j);
    }
  }
}

void DeformationGraph::Reset() {
  for (DeformationNode& n : nodes_) {
    n.R.setIdentity();
    n.t.setZero();
  }
  normal_maps_.assign(nodes_.size(), Eigen::Matrix3d::Identity());
  deformed_ = false;
}

NodeInfluence DeformationGraph::Influence(const Eigen::Vector3d& v, int32_t time) const {
  if (nodes_.empty()) throw std::invalid_argument("DeformationGraph::Influence: no nodes");
  // A NaN distance would break the ordering of the nearest-node search.
  if (!v.allFinite()) throw std::invalid_argument("DeformationGraph::Influence: non-finite point");
  const int n = static_cast<int>(nodes_.size());
  // Nearest node in time.
  auto it = std::lower_bound(nodes_.begin(), nodes_.end(), time,
                             [](const DeformationNode& a, int32_t t) { return a.time < t; });
  int nearest = static_cast<int>(it - nodes_.begin());
  if (nearest == n || (nearest > 0 && static_cast<int64_t>(time) - nodes_[nearest - 1].time <=
                                          static_cast<int64_t>(nodes_[nearest].time) - time)) {
    --nearest;
  }
  const int window = std::min(options_.candidate_window, n);
  const int start = std::clamp(nearest - window / 2, 0, n - window);
  std::array<std::pair<double, int>, 64> stack_cands;
  std::vector<std::pair<double, int>> heap_cands;
  std::pair<double, int>* cands = stack_cands.data();
  if (window > static_cast<int>(stack_cands.size())) {
    heap_cands.resize(window);
    cands = heap_cands.data();
  }
  for (int i = 0; i < window; ++i) {
    cands[i] = {(v - nodes_[start + i].g).squaredNorm(), start + i};
  }
  // (distance, index) pairs: ties resolve by index, so the result is deterministic.
  const int k = options_.k;
  std::partial_sort(cands, cands + k + 1, cands + window);
  NodeInfluence inf;
  inf.count = k;
  const double d_max = std::sqrt(cands[k].first);
  double sum = 0.0;
  for (int i = 0; i < k; ++i) {
    inf.node[i] = cands[i].second;
    const double w = d_max > 0.0 ? 1.0 - std::sqrt(cands[i].first) / d_max : 0.0;
    inf.weight[i] = w * w;
    sum += inf.weight[i];
  }
  for (int i = 0; i < k; ++i) {
    // All k as far away as the (k+1)th (coincident nodes): fall back to equal weights.
    inf.weight[i] = (sum > 0.0 && std::isfinite(sum)) ? inf.weight[i] / sum : 1.0 / k;
  }
  return inf;
}

double DeformationGraph::ConstraintError(const DeformationConstraint& c) const {
  const Eigen::Vector3d s = DeformPoint(c.source, c.source_time);
  const Eigen::Vector3d q =
      c.type == DeformationConstraint::Type::kRelative ? DeformPoint(c.target, c.target_time)
                                                       : c.target;
  return (s - q).norm();
}

double DeformationGraph::TotalCost(const std::vector<DeformationConstraint>& constraints) const {
  double rot = 0.0, reg = 0.0, con = 0.0;
  for (size_t j = 0; j < nodes_.size(); ++j) {
    const Eigen::Matrix3d& R = nodes_[j].R;
    const Eigen::Matrix3d C = R.transpose() * R;
    rot += C(0, 1) * C(0, 1) + C(0, 2) * C(0, 2) + C(1, 2) * C(1, 2);
    for (int i = 0; i < 3; ++i) rot += (C(i, i) - 1.0) * (C(i, i) - 1.0);
    for (int k : neighbours_[j]) {
      const DeformationNode& a = nodes_[j];
      const DeformationNode& b = nodes_[k];
      reg += (a.R * (b.g - a.g) + a.g + a.t - (b.g + b.t)).squaredNorm();
    }
  }
  for (const DeformationConstraint& c : constraints) {
    const double e = ConstraintError(c);
    con += e * e;
  }
  return options_.w_rot * rot + options_.w_reg * reg + options_.w_con * con;
}

DeformationResult DeformationGraph::Optimize(
    const std::vector<DeformationConstraint>& constraints) {
  if (nodes_.empty()) {
    throw std::invalid_argument("DeformationGraph::Optimize: the graph has no nodes");
  }
  for (size_t i = 0; i < constraints.size(); ++i) {
    if (!constraints[i].source.allFinite() || !constraints[i].target.allFinite()) {
      throw std::invalid_argument("DeformationGraph::Optimize: constraint " + std::to_string(i) +
                                  " has a non-finite point");
    }
  }
  Reset();
  DeformationResult result;
  auto mean_error = [&]() {
    double sum = 0.0;
    size_t count = 0;
    for (const DeformationConstraint& c : constraints) {
      if (c.type == DeformationConstraint::Type::kRelative) continue;
      sum += ConstraintError(c);
      ++count;
    }
    return count > 0 ? sum / static_cast<double>(count) : 0.0;
  };
  const bool any_point = std::any_of(constraints.begin(), constraints.end(), [](const auto& c) {
    return c.type != DeformationConstraint::Type::kRelative;
  });
  if (!any_point) {
    result.reason = constraints.empty() ? "no constraints" : "no point or pin constraints";
    return result;
  }
  result.cost_before = TotalCost(constraints);
  result.mean_error_before = mean_error();
  if (result.mean_error_before < options_.min_mean_error_before) {
    result.reason = "nothing to fix: mean constraint error before " +
                    std::to_string(result.mean_error_before) + " m < " +
                    std::to_string(options_.min_mean_error_before) + " m";
    result.cost_after = result.cost_before;
    result.mean_error_after = result.mean_error_before;
    return result;
  }

  std::vector<NodeParams> params(nodes_.size());
  for (size_t j = 0; j < nodes_.size(); ++j) params[j] = ToParams(nodes_[j]);
  ceres::Problem problem;
  const double sqrt_rot = std::sqrt(options_.w_rot);
  const double sqrt_reg = std::sqrt(options_.w_reg);
  const double sqrt_con = std::sqrt(options_.w_con);
  for (size_t j = 0; j < nodes_.size(); ++j) {
    problem.AddResidualBlock(
        new ceres::AutoDiffCostFunction<RotationCost, 6, kNodeParams>(new RotationCost(sqrt_rot)),
        nullptr, params[j].data());
  }
  for (size_t j = 0; j < nodes_.size(); ++j) {
    for (int k : neighbours_[j]) {
      problem.AddResidualBlock(
          new ceres::AutoDiffCostFunction<RegularisationCost, 3, kNodeParams, kNodeParams>(
              new RegularisationCost(nodes_[j].g, nodes_[k].g, sqrt_reg)),
          nullptr, params[j].data(), params[k].data());
    }
  }
  for (const DeformationConstraint& c : constraints) {
    auto functor = std::make_unique<ConstraintCost>();
    functor->sqrt_w = sqrt_con;
    functor->a = c.source;
    const bool relative = c.type == DeformationConstraint::Type::kRelative;
    if (relative) {
      functor->b = c.target;
    } else {
      functor->q = c.target;
    }
    std::vector<int> blocks;  // distinct node indices, in first-seen order
    auto slot_of = [&](int node) {
      auto f = std::find(blocks.begin(), blocks.end(), node);
      if (f != blocks.end()) return static_cast<size_t>(f - blocks.begin());
      blocks.push_back(node);
      functor->g.push_back(nodes_[node].g);
      functor->wa.push_back(0.0);
      functor->wb.push_back(0.0);
      return blocks.size() - 1;
    };
    const NodeInfluence ia = Influence(c.source, c.source_time);
    for (int i = 0; i < ia.count; ++i) functor->wa[slot_of(ia.node[i])] += ia.weight[i];
    if (relative) {
      const NodeInfluence ib = Influence(c.target, c.target_time);
      for (int i = 0; i < ib.count; ++i) functor->wb[slot_of(ib.node[i])] += ib.weight[i];
    }
    auto* cost = new ceres::DynamicAutoDiffCostFunction<ConstraintCost, 4>(functor.release());
    std::vector<double*> ptrs;
    for (int node : blocks) {
      cost->AddParameterBlock(kNodeParams);
      ptrs.push_back(params[node].data());
    }
    cost->SetNumResiduals(3);
    problem.AddResidualBlock(cost, nullptr, ptrs);
  }

  ceres::Solver::Options so;
  if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE)) {
    so.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    so.sparse_linear_algebra_library_type = ceres::SUITE_SPARSE;
  } else if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::EIGEN_SPARSE)) {
    so.linear_solver_type = ceres::SPARSE_NORMAL_CHOLESKY;
    so.sparse_linear_algebra_library_type = ceres::EIGEN_SPARSE;
  } else {
    so.linear_solver_type = ceres::DENSE_NORMAL_CHOLESKY;
  }
  so.max_num_iterations = options_.max_iterations;
  so.num_threads = options_.num_threads;
  so.logging_type = ceres::SILENT;
  ceres::Solver::Summary summary;
  const auto t0 = std::chrono::steady_clock::now();
  ceres::Solve(so, &problem, &summary);
  result.solve_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  // summary.iterations starts with the initial evaluation.
  result.iterations = std::max(0, static_cast<int>(summary.iterations.size()) - 1);

  bool finite = true;
  for (const NodeParams& p : params) {
    for (double x : p) finite = finite && std::isfinite(x);
  }
  if (summary.termination_type == ceres::FAILURE || !finite) {
    result.reason = "solver failed: " + summary.message;
    result.cost_after = result.cost_before;
    result.mean_error_after = result.mean_error_before;
    return result;
  }
  for (size_t j = 0; j < nodes_.size(); ++j) FromParams(params[j], nodes_[j]);
  deformed_ = true;  // ConstraintError/TotalCost must see the solution
  result.cost_after = TotalCost(constraints);
  result.mean_error_after = mean_error();
  const double max_after = std::max(options_.max_mean_error_after,
                                    options_.max_relative_error_after * result.mean_error_before);
  if (result.mean_error_after > max_after) {
    result.reason = "constraints not met: mean error after " +
                    std::to_string(result.mean_error_after) + " m > " + std::to_string(max_after) +
                    " m";
  } else if (result.cost_after > options_.max_total_cost_after) {
    result.reason = "residual too large after: " + std::to_string(result.cost_after) + " > " +
                    std::to_string(options_.max_total_cost_after);
  }
  if (!result.reason.empty()) {
    Reset();
    return result;
  }
  for (size_t j = 0; j < nodes_.size(); ++j) {
    const Eigen::FullPivLU<Eigen::Matrix3d> lu(nodes_[j].R);
    // E_rot keeps R near a rotation; a degenerate one falls back to R itself (exact for SO(3)).
    normal_maps_[j] = lu.isInvertible() ? Eigen::Matrix3d(lu.inverse().transpose()) : nodes_[j].R;
  }
  result.accepted = true;
  return result;
}

Eigen::Vector3d DeformationGraph::DeformPoint(const Eigen::Vector3d& v, int32_t time) const {
  if (!deformed_) return v;
  const NodeInfluence inf = Influence(v, time);
  Eigen::Vector3d out = Eigen::Vector3d::Zero();
  for (int i = 0; i < inf.count; ++i) {
    const DeformationNode& n = nodes_[inf.node[i]];
    out += inf.weight[i] * (n.R * (v - n.g) + n.g + n.t);
  }
  return out;
}

Eigen::Vector3d DeformationGraph::DeformNormal(const Eigen::Vector3d& normal,
                                               const Eigen::Vector3d& v, int32_t time) const {
  if (!deformed_) return normal;
  const NodeInfluence inf = Influence(v, time);
  Eigen::Vector3d out = Eigen::Vector3d::Zero();
  for (int i = 0; i < inf.count; ++i) out += inf.weight[i] * (normal_maps_[inf.node[i]] * normal);
  const double len = out.norm();
  return (len > 1e-12 && std::isfinite(len)) ? Eigen::Vector3d(out / len) : normal;
}

geometry::SE3 DeformationGraph::DeformPose(const geometry::SE3& T_world_cam, int32_t time) const {
  if (!deformed_) return T_world_cam;
  const Eigen::Vector3d c = T_world_cam.Translation();
  const NodeInfluence inf = Influence(c, time);
  const Eigen::Matrix3d R_pose = T_world_cam.RotationMatrix();
  Eigen::Vector3d c_new = Eigen::Vector3d::Zero();
  Eigen::Matrix3d M = Eigen::Matrix3d::Zero();
  for (int i = 0; i < inf.count; ++i) {
    const DeformationNode& n = nodes_[inf.node[i]];
    c_new += inf.weight[i] * (n.R * (c - n.g) + n.g + n.t);
    M += inf.weight[i] * n.R * R_pose;
  }
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(M, Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d U = svd.matrixU();
  if ((U * svd.matrixV().transpose()).determinant() < 0.0) U.col(2) *= -1.0;
  const Eigen::Matrix3d R = U * svd.matrixV().transpose();
  return geometry::SE3(geometry::SO3(R), c_new);
}

void DeformationGraph::DeformMap(SurfelMap& map) const {
  if (!deformed_) return;
  map.Transform([&](Surfel& s) {
    const Eigen::Vector3d v = s.position.cast<double>();
    const NodeInfluence inf = Influence(v, s.t0);
    Eigen::Vector3d p = Eigen::Vector3d::Zero(), nrm = Eigen::Vector3d::Zero();
    const Eigen::Vector3d n0 = s.normal.cast<double>();
    for (int i = 0; i < inf.count; ++i) {
      const DeformationNode& node = nodes_[inf.node[i]];
      p += inf.weight[i] * (node.R * (v - node.g) + node.g + node.t);
      nrm += inf.weight[i] * (normal_maps_[inf.node[i]] * n0);
    }
    s.position = p.cast<float>();
    const double len = nrm.norm();
    if (len > 1e-12 && std::isfinite(len)) s.normal = (nrm / len).cast<float>();
  });
}

}  // namespace hsdslam::dense
