#include "sparse/optimizer.h"

#include <ceres/ceres.h>

#include <cmath>
#include <unordered_map>

#include "sparse/reprojection.h"

namespace hsdslam::sparse {

namespace {

Intrinsics IntrinsicsOf(const Calibration& c) { return {c.fx, c.fy, c.cx, c.cy, c.bf}; }

Measurement MeasurementOf(const Features& f, size_t i) {
  const cv::KeyPoint& kp = f.keys_un[i];
  Measurement m;
  m.u = kp.pt.x;
  m.v = kp.pt.y;
  m.u_right = f.u_right[i];
  m.inv_sigma = std::sqrt(f.calib->inv_level_sigma2[kp.octave]);
  return m;
}

double Chi2(const geometry::SE3& T, const Eigen::Vector3d& p, const Measurement& m,
            const Intrinsics& K, bool* in_front) {
  Eigen::Vector3d r;
  *in_front = ReprojectionResidual(T, p, m, K, &r, nullptr, nullptr);
  return r.squaredNorm();
}

}  // namespace

int OptimizePose(Frame& frame) {
  if (!frame.T_cam_world) return 0;
  const Features& f = frame.features();
  const Intrinsics K = IntrinsicsOf(*f.calib);
  struct Edge {
    size_t idx;
    Measurement m;
    Eigen::Vector3d p;
    std::unique_ptr<ceres::CostFunction> cost;
  };
  std::vector<Edge> edges;
  for (size_t i = 0; i < frame.N(); ++i) {
    const auto& mp = frame.map_points[i];
    if (!mp) continue;
    frame.outlier[i] = false;
    Edge e{i, MeasurementOf(f, i), mp->position(), nullptr};
    if (e.m.Stereo()) {
      e.cost = std::make_unique<PoseOnlyReprojectionCost<3>>(e.m, K, e.p);
    } else {
      e.cost = std::make_unique<PoseOnlyReprojectionCost<2>>(e.m, K, e.p);
    }
    edges.push_back(std::move(e));
  }
  if (edges.size() < 3) return 0;

  SE3LeftManifold manifold;
  ceres::HuberLoss huber_mono(std::sqrt(kChi2Mono));
  ceres::HuberLoss huber_stereo(std::sqrt(kChi2Stereo));
  const PoseParams initial = ToParams(*frame.T_cam_world);
  PoseParams x = initial;
  ceres::Solver::Options options;
  options.linear_solver_type = ceres::DENSE_QR;
  options.max_num_iterations = 10;
  options.num_threads = 1;
  options.logging_type = ceres::SILENT;
  int num_bad = 0;
  for (int round = 0; round < 4; ++round) {
    x = initial;  // ORB-SLAM restarts every round; only the outlier labels carry
                  // over
    ceres::Problem problem(CallerOwnedProblemOptions());
    problem.AddParameterBlock(x.data(), 7, &manifold);
    int active = 0;
    for (auto& e : edges) {
      if (frame.outlier[e.idx]) continue;
      ceres::LossFunction* loss = nullptr;
      if (round < 3) loss = e.m.Stereo() ? &huber_stereo : &huber_mono;
      problem.AddResidualBlock(e.cost.get(), loss, x.data());
      ++active;
    }
    if (active < 10) break;
    ceres::Solver::Summary summary;
    ceres::Solve(options, &problem, &summary);
    const geometry::SE3 T = FromParams(x.data());
    num_bad = 0;
    for (auto& e : edges) {
      bool in_front = false;
      const double chi2 = Chi2(T, e.p, e.m, K, &in_front);
      const bool bad = !in_front || chi2 > (e.m.Stereo() ? kChi2Stereo : kChi2Mono);
      frame.outlier[e.idx] = bad;
      num_bad += bad ? 1 : 0;
    }
    if (static_cast<int>(edges.size()) - num_bad < 10) break;
  }
  frame.T_cam_world = FromParams(x.data());
  return static_cast<int>(edges.size()) - num_bad;
}

LocalBAStats LocalBundleAdjustment(const std::shared_ptr<KeyFrame>& kf, Map& map,
                                   const std::atomic<bool>* abort, int iterations) {
  LocalBAStats stats;
  struct Obs {
    std::shared_ptr<KeyFrame> kf;
    std::shared_ptr<MapPoint> mp;
    int idx;
    Measurement m;
    size_t pose_slot, point_slot;
  };
  std::vector<std::shared_ptr<KeyFrame>> kfs;  // local first, then fixed
  std::vector<std::shared_ptr<MapPoint>> points;
  std::vector<PoseParams> poses;
  std::vector<std::array<double, 3>> positions;
  std::vector<bool> fixed;
  std::vector<Obs> obs;
  Intrinsics K;
  {
    std::lock_guard<std::mutex> lock(map.mutex());
    if (kf->bad()) return stats;
    K = IntrinsicsOf(kf->calib());
    std::unordered_map<uint64_t, size_t> kf_slot;
    const auto first_id = map.InitialKeyFrameId();
    int num_fixed = 0;
    auto add_kf = [&](const std::shared_ptr<KeyFrame>& k, bool is_fixed) {
      kf_slot[k->id()] = kfs.size();
      kfs.push_back(k);
      poses.push_back(ToParams(k->T_cam_world()));
      const bool f = is_fixed || k->id() == first_id;
      fixed.push_back(f);
      num_fixed += f ? 1 : 0;
    };
    add_kf(kf, false);
    for (const auto& n : kf->Covisibles()) add_kf(n, false);
    stats.keyframes = static_cast<int>(kfs.size());
    std::unordered_map<uint64_t, size_t> mp_slot;
    for (size_t s = 0; s < static_cast<size_t>(stats.keyframes); ++s) {
      for (const auto& mp : kfs[s]->map_points()) {
        if (!mp || mp->bad() || mp_slot.count(mp->id()) != 0) continue;
        mp_slot[mp->id()] = points.size();
        points.push_back(mp);
        const Eigen::Vector3d& p = mp->position();
        positions.push_back({p.x(), p.y(), p.z()});
      }
    }
    // Observers of local points outside the window constrain it without moving.
    for (const auto& mp : points) {
      for (const auto& [id, idx] : mp->observations()) {
        if (kf_slot.count(id) != 0) continue;
        if (auto other = map.GetKeyFrame(id)) add_kf(other, true);
      }
    }
    stats.fixed_keyframes = num_fixed;
    stats.points = static_cast<int>(points.size());
    if (num_fixed == 0 || points.empty()) return stats;
    for (size_t pi = 0; pi < points.size(); ++pi) {
      for (const auto& [id, idx] : points[pi]->observations()) {
        auto it = kf_slot.find(id);
        if (it == kf_slot.end()) continue;
        const auto& k = kfs[it->second];
        obs.push_back({k, points[pi], idx, MeasurementOf(k->features(), idx), it->second, pi});
      }
    }
  }
  stats.observations = static_cast<int>(obs.size());

  SE3LeftManifold manifold;
  ceres::HuberLoss huber_mono(std::sqrt(kChi2Mono));
  ceres::HuberLoss huber_stereo(std::sqrt(kChi2Stereo));
  std::vector<std::unique_ptr<ceres::CostFunction>> costs;
  costs.reserve(obs.size());
  ceres::Problem problem(CallerOwnedProblemOptions());
  for (size_t s = 0; s < kfs.size(); ++s) {
    problem.AddParameterBlock(poses[s].data(), 7, &manifold);
    if (fixed[s]) problem.SetParameterBlockConstant(poses[s].data());
  }
  for (const auto& o : obs) {
    if (o.m.Stereo()) {
      costs.push_back(std::make_unique<ReprojectionCost<3>>(o.m, K));
    } else {
      costs.push_back(std::make_unique<ReprojectionCost<2>>(o.m, K));
    }
    problem.AddResidualBlock(costs.back().get(), o.m.Stereo() ? &huber_stereo : &huber_mono,
                             poses[o.pose_slot].data(), positions[o.point_slot].data());
  }
  ceres::Solver::Options options = BundleAdjustmentSolverOptions(iterations);
  AbortCallback callback(abort);
  options.callbacks.push_back(&callback);
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  stats.aborted = summary.termination_type == ceres::USER_FAILURE;
  stats.ran = true;

  std::lock_guard<std::mutex> lock(map.mutex());
  for (const auto& o : obs) {
    if (o.kf->bad() || o.mp->bad()) continue;
    const auto idx = o.mp->IndexIn(o.kf->id());
    if (!idx || *idx != o.idx) continue;
    bool in_front = false;
    const Eigen::Vector3d p(positions[o.point_slot][0], positions[o.point_slot][1],
                            positions[o.point_slot][2]);
    const double chi2 = Chi2(FromParams(poses[o.pose_slot].data()), p, o.m, K, &in_front);
    if (!in_front || chi2 > (o.m.Stereo() ? kChi2Stereo : kChi2Mono)) {
      map.EraseObservation(o.mp, o.kf->id());
      ++stats.outliers_erased;
    }
  }
  for (size_t s = 0; s < kfs.size(); ++s) {
    if (!fixed[s] && !kfs[s]->bad()) kfs[s]->SetPose(FromParams(poses[s].data()));
  }
  for (size_t pi = 0; pi < points.size(); ++pi) {
    if (points[pi]->bad()) continue;
    points[pi]->set_position(Eigen::Vector3d(positions[pi][0], positions[pi][1], positions[pi][2]));
    map.UpdateNormalAndDepth(*points[pi]);
  }
  return stats;
}

}  // namespace hsdslam::sparse
