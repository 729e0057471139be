#include "eval/surface_metrics.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <limits>
#include <memory>
#include <numeric>
#include <sstream>
#include <stdexcept>
#include <utility>

#include <Eigen/Eigenvalues>
#include <fmt/format.h>
#include <nanoflann.hpp>
#include <nlohmann/json.hpp>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include "geometry/umeyama.h"

namespace hsdslam::eval {

namespace {

using geometry::Vec3;

constexpr double kRadToDeg = 180.0 / M_PI;
// Queries per task: large enough to amortise scheduling, small enough to balance two cores.
constexpr size_t kGrain = 2048;

// nanoflann reads the points through this adaptor; the tree stores indices only.
struct CloudAdaptor {
  const std::vector<Vec3>* points = nullptr;
  size_t kdtree_get_point_count() const { return points->size(); }
  double kdtree_get_pt(size_t i, size_t dim) const { return (*points)[i][static_cast<int>(dim)]; }
  template <class Box>
  bool kdtree_get_bbox(Box& /*box*/) const {
    return false;
  }
};

using KdTreeIndex =
    nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<double, CloudAdaptor>,
                                        CloudAdaptor, 3, uint32_t>;

class KdTree {
 public:
  explicit KdTree(const std::vector<Vec3>& points) {
    if (points.empty()) throw std::invalid_argument("nearest neighbours: the reference is empty");
    if (points.size() >= std::numeric_limits<uint32_t>::max()) {
      throw std::invalid_argument("nearest neighbours: more than 2^32 reference points");
    }
    adaptor_.points = &points;
    index_ = std::make_unique<KdTreeIndex>(3, adaptor_,
                                           nanoflann::KDTreeSingleIndexAdaptorParams(16));
  }

  // Index and squared distance of the nearest point.
  std::pair<uint32_t, double> Nearest(const Vec3& q) const {
    uint32_t index = 0;
    double d2 = 0.0;
    index_->knnSearch(q.data(), 1, &index, &d2);
    return {index, d2};
  }

  // Indices of the k nearest points (fewer when the tree holds fewer), nearest first.
  std::vector<uint32_t> KNearest(const Vec3& q, size_t k) const {
    std::vector<uint32_t> indices(k);
    std::vector<double> d2(k);
    indices.resize(index_->knnSearch(q.data(), k, indices.data(), d2.data()));
    return indices;
  }

 private:
  CloudAdaptor adaptor_;
  std::unique_ptr<KdTreeIndex> index_;
};

// Nearest neighbour of every query; each task writes only its own slots, so the result does not
// depend on the scheduling.
void QueryAll(const KdTree& tree, const std::vector<Vec3>& queries, std::vector<uint32_t>* indices,
              std::vector<double>* distances) {
  distances->resize(queries.size());
  if (indices != nullptr) indices->resize(queries.size());
  tbb::parallel_for(tbb::blocked_range<size_t>(0, queries.size(), kGrain),
                    [&](const tbb::blocked_range<size_t>& r) {
                      for (size_t i = r.begin(); i != r.end(); ++i) {
                        const auto [index, d2] = tree.Nearest(queries[i]);
                        (*distances)[i] = std::sqrt(d2);
                        if (indices != nullptr) (*indices)[i] = index;
                      }
                    });
}

std::vector<Vec3> Transform(const geometry::SE3& T, const std::vector<Vec3>& points) {
  std::vector<Vec3> out(points.size());
  tbb::parallel_for(tbb::blocked_range<size_t>(0, points.size(), kGrain),
                    [&](const tbb::blocked_range<size_t>& r) {
                      for (size_t i = r.begin(); i != r.end(); ++i) out[i] = T * points[i];
                    });
  return out;
}

void CheckFinite(const std::vector<Vec3>& points, const char* what) {
  for (size_t i = 0; i < points.size(); ++i) {
    if (!points[i].allFinite()) {
      throw std::invalid_argument(fmt::format("{} point {} has non-finite coordinates", what, i));
    }
  }
}

void CheckNonEmpty(const std::vector<Vec3>& points, const char* what) {
  if (points.empty()) throw std::invalid_argument(std::string(what) + " cloud has no points");
}

double FractionAtMost(const std::vector<double>& values, double bound) {
  if (values.empty()) return 0.0;
  const auto n = std::count_if(values.begin(), values.end(), [&](double v) { return v <= bound; });
  return static_cast<double>(n) / static_cast<double>(values.size());
}

// One Gauss-Newton step of sum_i (n_i . (step * p_i - q_i))^2 about step = identity, with the
// left perturbation p -> p + omega x p + rho, so the row of pair i is [n_i^T, (p_i x n_i)^T].
geometry::SE3 PointToPlaneStep(const std::vector<Vec3>& src, const std::vector<Vec3>& dst,
                               const std::vector<Vec3>& normals) {
  Eigen::Matrix<double, 6, 6> H = Eigen::Matrix<double, 6, 6>::Zero();
  geometry::Vec6 g = geometry::Vec6::Zero();
  for (size_t i = 0; i < src.size(); ++i) {
    geometry::Vec6 J;
    J << normals[i], src[i].cross(normals[i]);
    const double r = normals[i].dot(src[i] - dst[i]);
    H.noalias() += J * J.transpose();
    g += J * r;
  }
  // A whisper of damping keeps directions that the scene leaves unconstrained (one plane) at a
  // zero update instead of a blow-up; it does not move the fixed point (g = 0 there).
  const double damping = 1e-9 * std::max(H.trace(), 1e-12);
  H.diagonal().array() += damping;
  const geometry::Vec6 xi = H.ldlt().solve(-g);
  if (!xi.allFinite()) throw std::invalid_argument("ICP: point-to-plane system is degenerate");
  return geometry::SE3::Exp(xi);
}

}  // namespace

IcpMethod ParseIcpMethod(const std::string& name) {
  if (name == "point") return IcpMethod::kPointToPoint;
  if (name == "plane") return IcpMethod::kPointToPlane;
  throw std::invalid_argument("unknown ICP method '" + name + "' (use point or plane)");
}

std::string IcpMethodName(IcpMethod method) {
  return method == IcpMethod::kPointToPoint ? "point-to-point" : "point-to-plane";
}

std::vector<Vec3> EstimateNormals(const std::vector<Vec3>& points, int k) {
  if (k < 3) throw std::invalid_argument("EstimateNormals: k must be at least 3");
  if (points.size() < 3) throw std::invalid_argument("EstimateNormals: fewer than 3 points");
  const KdTree tree(points);
  std::vector<Vec3> normals(points.size());
  tbb::parallel_for(tbb::blocked_range<size_t>(0, points.size(), kGrain / 8),
                    [&](const tbb::blocked_range<size_t>& r) {
                      for (size_t i = r.begin(); i != r.end(); ++i) {
                        const std::vector<uint32_t> nn =
                            tree.KNearest(points[i], static_cast<size_t>(k));
                        Vec3 mean = Vec3::Zero();
                        for (uint32_t j : nn) mean += points[j];
                        mean /= static_cast<double>(nn.size());
                        geometry::Mat3 cov = geometry::Mat3::Zero();
                        for (uint32_t j : nn) {
                          const Vec3 d = points[j] - mean;
                          cov.noalias() += d * d.transpose();
                        }
                        // Eigenvalues ascending: the first vector is the normal.
                        const Eigen::SelfAdjointEigenSolver<geometry::Mat3> eig(cov);
                        normals[i] = eig.eigenvectors().col(0).normalized();
                      }
                    });
  return normals;
}

SurfaceAlignment ParseSurfaceAlignment(const std::string& name) {
  if (name == "none") return SurfaceAlignment::kNone;
  if (name == "icp") return SurfaceAlignment::kIcp;
  throw std::invalid_argument("unknown surface alignment '" + name + "' (use none or icp)");
}

std::string SurfaceAlignmentName(SurfaceAlignment alignment) {
  return alignment == SurfaceAlignment::kIcp ? "icp" : "none";
}

void IcpOptions::Check() const {
  if (max_iterations < 1) {
    throw std::invalid_argument("IcpOptions: max_iterations must be at least 1, got " +
                                std::to_string(max_iterations));
  }
  if (!(max_correspondence_m > 0.0) || !std::isfinite(max_correspondence_m)) {
    throw std::invalid_argument("IcpOptions: max_correspondence_m must be positive and finite");
  }
  if (!(trim_fraction > 0.0 && trim_fraction <= 1.0)) {
    throw std::invalid_argument("IcpOptions: trim_fraction must be in (0, 1], got " +
                                std::to_string(trim_fraction));
  }
  if (!(min_step_translation_m >= 0.0) || !(min_step_rotation_rad >= 0.0)) {
    throw std::invalid_argument("IcpOptions: the convergence thresholds must be non-negative");
  }
  if (min_correspondences < 6) {
    throw std::invalid_argument("IcpOptions: min_correspondences must be at least 6");
  }
  if (normal_neighbors < 3) {
    throw std::invalid_argument("IcpOptions: normal_neighbors must be at least 3");
  }
}

void SurfaceEvalOptions::Check() const {
  if (!(voxel_m >= 0.0) || !std::isfinite(voxel_m)) {
    throw std::invalid_argument("SurfaceEvalOptions: voxel_m must be finite and >= 0 (0 = off)");
  }
  if (!(max_dist_m >= 0.0) || !std::isfinite(max_dist_m)) {
    throw std::invalid_argument(
        "SurfaceEvalOptions: max_dist_m must be finite and >= 0 (0 = no cap)");
  }
  if (!(threshold_m > 0.0) || !std::isfinite(threshold_m)) {
    throw std::invalid_argument("SurfaceEvalOptions: threshold_m must be positive and finite");
  }
  if (alignment == SurfaceAlignment::kIcp) icp.Check();
}

std::vector<Vec3> VoxelDownsample(const std::vector<Vec3>& points, double voxel_m) {
  if (!(voxel_m >= 0.0) || !std::isfinite(voxel_m)) {
    throw std::invalid_argument("VoxelDownsample: voxel size must be finite and >= 0");
  }
  CheckFinite(points, "VoxelDownsample:");
  if (voxel_m == 0.0 || points.empty()) return points;
  // Integer keys stay exact well below 2^53; beyond that the grid is meaningless anyway.
  constexpr double kMaxKey = 1e15;
  using Key = std::array<int64_t, 3>;
  std::vector<Key> keys(points.size());
  for (size_t i = 0; i < points.size(); ++i) {
    for (int d = 0; d < 3; ++d) {
      const double k = std::floor(points[i][d] / voxel_m);
      if (!(std::abs(k) < kMaxKey)) {
        throw std::invalid_argument(fmt::format(
            "VoxelDownsample: voxel {} m is too fine for point {} ({}, {}, {})", voxel_m, i,
            points[i].x(), points[i].y(), points[i].z()));
      }
      keys[i][d] = static_cast<int64_t>(k);
    }
  }
  std::vector<size_t> order(points.size());
  std::iota(order.begin(), order.end(), size_t{0});
  // Ties broken by input index, so each centroid sums its points in a fixed order.
  std::sort(order.begin(), order.end(), [&](size_t a, size_t b) {
    return keys[a] != keys[b] ? keys[a] < keys[b] : a < b;
  });
  std::vector<Vec3> out;
  size_t begin = 0;
  while (begin < order.size()) {
    size_t end = begin;
    Vec3 sum = Vec3::Zero();
    while (end < order.size() && keys[order[end]] == keys[order[begin]]) {
      sum += points[order[end]];
      ++end;
    }
    out.push_back(sum / static_cast<double>(end - begin));
    begin = end;
  }
  return out;
}

std::vector<double> NearestNeighborDistances(const std::vector<Vec3>& queries,
                                             const std::vector<Vec3>& reference) {
  const KdTree tree(reference);
  std::vector<double> distances;
  QueryAll(tree, queries, nullptr, &distances);
  return distances;
}

IcpResult AlignIcp(const std::vector<Vec3>& est, const std::vector<Vec3>& ref,
                   const IcpOptions& options, const geometry::SE3& initial) {
  options.Check();
  CheckNonEmpty(est, "ICP: model");
  CheckNonEmpty(ref, "ICP: reference");
  const KdTree tree(ref);
  std::vector<Vec3> ref_normals;
  if (options.method == IcpMethod::kPointToPlane) {
    if (ref.size() < 3) throw std::invalid_argument("ICP: the reference has fewer than 3 points");
    ref_normals = EstimateNormals(ref, options.normal_neighbors);
  }
  IcpResult result;
  result.T_ref_est = initial;
  std::vector<uint32_t> nn;
  std::vector<double> dist;
  for (int it = 0; it < options.max_iterations; ++it) {
    const std::vector<Vec3> moved = Transform(result.T_ref_est, est);
    QueryAll(tree, moved, &nn, &dist);
    std::vector<size_t> pairs;
    for (size_t i = 0; i < moved.size(); ++i) {
      if (dist[i] <= options.max_correspondence_m) pairs.push_back(i);
    }
    // Trimming keeps the closest pairs; ties by index keep the choice deterministic.
    std::sort(pairs.begin(), pairs.end(), [&](size_t a, size_t b) {
      return dist[a] != dist[b] ? dist[a] < dist[b] : a < b;
    });
    const auto keep = static_cast<size_t>(
        std::ceil(options.trim_fraction * static_cast<double>(pairs.size())));
    pairs.resize(std::min(keep, pairs.size()));
    if (pairs.size() < options.min_correspondences) {
      if (it == 0) {
        throw std::invalid_argument(fmt::format(
            "ICP: only {} of {} model points are correspondences within {} m of the reference "
            "(need {}); the clouds are too small or too far apart for ICP",
            pairs.size(), est.size(), options.max_correspondence_m,
            options.min_correspondences));
      }
      break;  // keep the last good estimate
    }
    std::sort(pairs.begin(), pairs.end());
    std::vector<Vec3> src(pairs.size());
    std::vector<Vec3> dst(pairs.size());
    for (size_t k = 0; k < pairs.size(); ++k) {
      src[k] = moved[pairs[k]];
      dst[k] = ref[nn[pairs[k]]];
    }
    geometry::SE3 step;
    if (options.method == IcpMethod::kPointToPoint) {
      const geometry::AlignmentResult fit =
          geometry::UmeyamaAlign(src, dst, /*with_scale=*/false);
      step = fit.T_dst_src.ToSE3();
      result.rmse = fit.rmse;
    } else {
      std::vector<Vec3> normals(pairs.size());
      for (size_t k = 0; k < pairs.size(); ++k) normals[k] = ref_normals[nn[pairs[k]]];
      step = PointToPlaneStep(src, dst, normals);
      double sum_sq = 0.0;
      for (size_t k = 0; k < pairs.size(); ++k) {
        const double r = normals[k].dot(step * src[k] - dst[k]);
        sum_sq += r * r;
      }
      result.rmse = std::sqrt(sum_sq / static_cast<double>(pairs.size()));
    }
    result.T_ref_est = step * result.T_ref_est;
    result.iterations = it + 1;
    result.correspondences = pairs.size();
    if (step.Translation().norm() < options.min_step_translation_m &&
        step.Rotation().AngleRad() < options.min_step_rotation_rad) {
      result.converged = true;
      break;
    }
  }
  return result;
}

SurfaceEvaluation EvaluateSurface(const std::vector<Vec3>& est_in, const std::vector<Vec3>& ref_in,
                                  const SurfaceEvalOptions& options) {
  options.Check();
  CheckNonEmpty(est_in, "model");
  CheckNonEmpty(ref_in, "reference");
  CheckFinite(est_in, "model");
  CheckFinite(ref_in, "reference");
  SurfaceEvaluation ev;
  ev.est_input_points = est_in.size();
  ev.ref_input_points = ref_in.size();
  ev.voxel_m = options.voxel_m;
  ev.alignment = options.alignment;
  ev.icp_method = options.icp.method;
  ev.max_dist_m = options.max_dist_m;
  ev.threshold_m = options.threshold_m;

  std::vector<Vec3> est = VoxelDownsample(est_in, options.voxel_m);
  const std::vector<Vec3> ref = VoxelDownsample(ref_in, options.voxel_m);
  ev.est_points = est.size();
  ev.ref_points = ref.size();
  if (options.alignment == SurfaceAlignment::kIcp) {
    ev.icp = AlignIcp(est, ref, options.icp);
    est = Transform(ev.icp.T_ref_est, est);
  }

  const std::vector<double> acc = NearestNeighborDistances(est, ref);
  ev.accuracy_within_threshold = FractionAtMost(acc, options.threshold_m);
  if (options.max_dist_m > 0.0) {
    std::vector<double> kept;
    kept.reserve(acc.size());
    for (double d : acc) {
      if (d <= options.max_dist_m) kept.push_back(d);
    }
    if (kept.empty()) {
      throw std::invalid_argument(
          fmt::format("no model point lies within the distance cap of {} m of the reference",
                      options.max_dist_m));
    }
    ev.outlier_fraction = 1.0 - static_cast<double>(kept.size()) / static_cast<double>(acc.size());
    ev.accuracy = ComputeStats(std::move(kept));
  } else {
    ev.accuracy = ComputeStats(acc);
  }

  const std::vector<double> comp = NearestNeighborDistances(ref, est);
  ev.completeness_fraction = FractionAtMost(comp, options.threshold_m);
  ev.completeness = ComputeStats(comp);
  return ev;
}

nlohmann::json ToJson(const SurfaceEvaluation& ev) {
  using nlohmann::json;
  auto stats = [](const ErrorStats& s) {
    return json{{"rmse", s.rmse}, {"mean", s.mean}, {"median", s.median},
                {"max", s.max},   {"min", s.min},   {"count", s.count}};
  };
  json j;
  j["points"] = {{"est", ev.est_points},
                 {"ref", ev.ref_points},
                 {"est_input", ev.est_input_points},
                 {"ref_input", ev.ref_input_points},
                 {"voxel_m", ev.voxel_m}};
  const geometry::SE3& T = ev.icp.T_ref_est;
  const Eigen::Quaterniond& q = T.Rotation().Quaternion();
  json matrix = json::array();
  const geometry::Mat4 M = T.Matrix();
  for (int r = 0; r < 4; ++r) matrix.push_back({M(r, 0), M(r, 1), M(r, 2), M(r, 3)});
  j["align"] = {{"method", SurfaceAlignmentName(ev.alignment)},
                {"icp_method", ev.alignment == SurfaceAlignment::kIcp
                                   ? json(IcpMethodName(ev.icp_method))
                                   : json(nullptr)},
                {"iterations", ev.icp.iterations},
                {"converged", ev.icp.converged},
                {"correspondences", ev.icp.correspondences},
                {"rmse", ev.icp.rmse},
                {"translation", {T.Translation().x(), T.Translation().y(), T.Translation().z()}},
                {"quaternion_xyzw", {q.x(), q.y(), q.z(), q.w()}},
                {"rotation_deg", T.Rotation().AngleRad() * kRadToDeg},
                {"T_ref_est", matrix}};
  json acc = stats(ev.accuracy);
  acc["max_dist"] = ev.max_dist_m > 0.0 ? json(ev.max_dist_m) : json(nullptr);
  acc["outlier_fraction"] = ev.outlier_fraction;
  acc["fraction_within_threshold"] = ev.accuracy_within_threshold;
  acc["definition"] =
      "distance from each model point to its nearest reference point, metres; with max_dist, "
      "points beyond it are left out and counted in outlier_fraction";
  j["accuracy"] = acc;
  json comp = stats(ev.completeness);
  comp["threshold"] = ev.threshold_m;
  comp["fraction"] = ev.completeness_fraction;
  comp["definition"] =
      "mean etc.: distance from each reference point to its nearest model point, metres; "
      "fraction: share of reference points whose nearest model point is within threshold";
  j["completeness"] = comp;
  return j;
}

std::string FormatTable(const SurfaceEvaluation& ev) {
  std::ostringstream out;
  out << fmt::format("points: model {} (of {} read), reference {} (of {} read)", ev.est_points,
                     ev.est_input_points, ev.ref_points, ev.ref_input_points);
  if (ev.voxel_m > 0.0) {
    out << fmt::format(", voxel {:.3f} m (centroid per voxel)\n", ev.voxel_m);
  } else {
    out << ", no downsampling\n";
  }
  out << "alignment: " << SurfaceAlignmentName(ev.alignment);
  if (ev.alignment == SurfaceAlignment::kIcp) {
    const geometry::SE3& T = ev.icp.T_ref_est;
    out << fmt::format(
        " ({}, trimmed), {} iterations, {}, {} pairs, rmse {:.6f} m\n"
        "  T_ref_est: translation [{:.6f}, {:.6f}, {:.6f}] m, rotation {:.6f} deg",
        IcpMethodName(ev.icp_method), ev.icp.iterations,
        ev.icp.converged ? "converged" : "NOT converged",
        ev.icp.correspondences, ev.icp.rmse, T.Translation().x(), T.Translation().y(),
        T.Translation().z(), T.Rotation().AngleRad() * kRadToDeg);
  }
  out << "\n\n";
  out << fmt::format("{:<34}{:>12}{:>12}{:>12}{:>12}\n", "metric", "mean", "median", "rmse",
                     "max");
  const ErrorStats& a = ev.accuracy;
  const ErrorStats& c = ev.completeness;
  out << fmt::format("{:<34}{:>12.6f}{:>12.6f}{:>12.6f}{:>12.6f}\n",
                     "accuracy [m] (model -> ref)", a.mean, a.median, a.rmse, a.max);
  out << fmt::format("{:<34}{:>12.6f}{:>12.6f}{:>12.6f}{:>12.6f}\n",
                     "completeness [m] (ref -> model)", c.mean, c.median, c.rmse, c.max);
  out << "\n";
  if (ev.max_dist_m > 0.0) {
    out << fmt::format(
        "accuracy: {:.2f}% of model points are farther than {:.3f} m from the reference and are "
        "left out of the accuracy statistics\n",
        100.0 * ev.outlier_fraction, ev.max_dist_m);
  }
  out << fmt::format(
      "completeness: {:.2f}% of reference points have a model point within {:.3f} m\n",
      100.0 * ev.completeness_fraction, ev.threshold_m);
  out << fmt::format(
      "precision:    {:.2f}% of model points have a reference point within {:.3f} m\n",
      100.0 * ev.accuracy_within_threshold, ev.threshold_m);
  return out.str();
}

}  // namespace hsdslam::eval
