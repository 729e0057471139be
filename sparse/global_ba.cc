#include "sparse/global_ba.h"

#include <ceres/ceres.h>

#include <array>
#include <cmath>
#include <deque>
#include <memory>
#include <set>
#include <unordered_map>

#include "sparse/optimizer.h"
#include "sparse/reprojection.h"

namespace hsdslam::sparse {

MapSnapshot SnapshotMap(const Map& map) {
  MapSnapshot s;
  s.fixed_kf_id = map.InitialKeyFrameId();
  std::unordered_map<uint64_t, size_t> kf_slot;
  for (const auto& kf : map.KeyFrames()) {
    if (kf->bad()) continue;
    if (s.kf_ids.empty()) {
      const Calibration& c = kf->calib();
      s.fx = c.fx;
      s.fy = c.fy;
      s.cx = c.cx;
      s.cy = c.cy;
      s.bf = c.bf;
    }
    kf_slot[kf->id()] = s.kf_ids.size();
    s.kf_ids.push_back(kf->id());
    s.T_cam_world.push_back(kf->T_cam_world());
  }
  for (const auto& mp : map.MapPoints()) {
    if (mp->bad()) continue;
    const size_t slot = s.point_ids.size();
    bool any = false;
    for (const auto& [kf_id, idx] : mp->observations()) {
      auto it = kf_slot.find(kf_id);
      if (it == kf_slot.end()) continue;
      const Features& f = map.GetKeyFrame(kf_id)->features();
      const cv::KeyPoint& kp = f.keys_un[idx];
      s.observations.push_back({it->second, slot, kp.pt.x, kp.pt.y, f.u_right[idx],
                                std::sqrt(f.calib->inv_level_sigma2[kp.octave])});
      any = true;
    }
    if (!any) continue;
    s.point_ids.push_back(mp->id());
    s.positions.push_back(mp->position());
  }
  return s;
}

GlobalBAResult GlobalBundleAdjustment(const MapSnapshot& s, int iterations,
                                      const std::atomic<bool>* abort) {
  GlobalBAResult result;
  std::vector<PoseParams> poses;
  for (const auto& T : s.T_cam_world) poses.push_back(ToParams(T));
  std::vector<std::array<double, 3>> positions;
  for (const auto& p : s.positions) positions.push_back({p.x(), p.y(), p.z()});
  const Intrinsics K{s.fx, s.fy, s.cx, s.cy, s.bf};

  SE3LeftManifold manifold;
  ceres::HuberLoss huber_mono(std::sqrt(kChi2Mono));
  ceres::HuberLoss huber_stereo(std::sqrt(kChi2Stereo));
  std::vector<std::unique_ptr<ceres::CostFunction>> costs;
  costs.reserve(s.observations.size());
  ceres::Problem problem(CallerOwnedProblemOptions());
  for (size_t k = 0; k < poses.size(); ++k) {
    problem.AddParameterBlock(poses[k].data(), 7, &manifold);
    if (s.fixed_kf_id && s.kf_ids[k] == *s.fixed_kf_id) {
      problem.SetParameterBlockConstant(poses[k].data());
    }
  }
  for (const auto& o : s.observations) {
    Measurement m;
    m.u = o.u;
    m.v = o.v;
    m.u_right = o.u_right;
    m.inv_sigma = o.inv_sigma;
    // A point behind the camera has no residual the solver can evaluate (reprojection.h).
    Eigen::Vector3d r;
    if (!ReprojectionResidual(s.T_cam_world[o.kf_slot], s.positions[o.point_slot], m, K, &r,
                              nullptr, nullptr)) {
      continue;
    }
    if (m.Stereo()) {
      costs.push_back(std::make_unique<ReprojectionCost<3>>(m, K));
    } else {
      costs.push_back(std::make_unique<ReprojectionCost<2>>(m, K));
    }
    problem.AddResidualBlock(costs.back().get(), m.Stereo() ? &huber_stereo : &huber_mono,
                             poses[o.kf_slot].data(), positions[o.point_slot].data());
  }
  if (!costs.empty()) {
    ceres::Solver::Options options = BundleAdjustmentSolverOptions(iterations);
    // After a loop the first full steps from Ceres' default radius (1e4) move some point with no
    // parallax (near the direction of travel, no depth) behind a camera and are all rejected: 3-5
    // of the iterations went that way. Starting more damped skips them.
    options.initial_trust_region_radius = 1e2;
    options.linear_solver_ordering = PointsFirstOrdering(problem, positions, poses);
    AbortCallback callback(abort);
    options.callbacks.push_back(&callback);
    ceres::Solver::Summary summary;
    ceres::Solve(options, &problem, &summary);
    result.aborted = summary.termination_type == ceres::USER_FAILURE;
    result.initial_cost = summary.initial_cost;
    result.final_cost = summary.final_cost;
    result.iterations = static_cast<int>(summary.iterations.size());
  }
  for (size_t k = 0; k < poses.size(); ++k) {
    result.T_cam_world[s.kf_ids[k]] = FromParams(poses[k].data());
  }
  for (size_t p = 0; p < positions.size(); ++p) {
    result.positions[s.point_ids[p]] =
        Eigen::Vector3d(positions[p][0], positions[p][1], positions[p][2]);
  }
  return result;
}

GlobalBAMergeStats MergeGlobalBAResult(const GlobalBAResult& result, Map& map) {
  GlobalBAMergeStats stats;
  const auto keyframes = map.KeyFrames();
  std::map<uint64_t, geometry::SE3> target;  // new T_cam_world per keyframe
  for (const auto& kf : keyframes) {
    if (kf->bad()) continue;
    auto it = result.T_cam_world.find(kf->id());
    if (it != result.T_cam_world.end()) target[kf->id()] = it->second;
  }
  // Keyframes created during the solve follow their spanning-tree parent: T_child stays the same
  // relative to it (ORB-SLAM's mTcwGBA propagation from the origin).
  std::deque<std::shared_ptr<KeyFrame>> queue;
  for (const auto& kf : keyframes) {
    if (!kf->bad() && !kf->parent() && target.count(kf->id()) != 0) queue.push_back(kf);
  }
  std::set<uint64_t> visited;
  while (!queue.empty()) {
    auto kf = queue.front();
    queue.pop_front();
    if (!visited.insert(kf->id()).second) continue;
    for (const auto& child : kf->children()) {
      if (!child || child->bad()) continue;
      if (target.count(child->id()) == 0) {
        target[child->id()] =
            child->T_cam_world() * kf->T_cam_world().Inverse() * target.at(kf->id());
        ++stats.keyframes_propagated;
      }
      queue.push_back(child);
    }
  }
  std::map<uint64_t, geometry::SE3> before;
  for (const auto& kf : keyframes) {
    if (kf->bad()) continue;
    auto it = target.find(kf->id());
    if (it == target.end()) {
      ++stats.keyframes_unreached;
      continue;
    }
    before[kf->id()] = kf->T_cam_world();
    kf->SetPose(it->second);
    if (result.T_cam_world.count(kf->id()) != 0) ++stats.keyframes_from_ba;
  }
  for (const auto& mp : map.MapPoints()) {
    if (mp->bad()) continue;
    auto it = result.positions.find(mp->id());
    if (it != result.positions.end()) {
      mp->set_position(it->second);
      ++stats.points_from_ba;
    } else {
      // A point created during the solve moves with its reference keyframe (or any observer).
      std::shared_ptr<KeyFrame> ref = map.GetKeyFrame(mp->reference_kf_id());
      if (!ref || ref->bad() || before.count(ref->id()) == 0) {
        ref = nullptr;
        for (const auto& [kf_id, idx] : mp->observations()) {
          auto k = map.GetKeyFrame(kf_id);
          if (k && !k->bad() && before.count(kf_id) != 0) {
            ref = k;
            break;
          }
        }
      }
      if (!ref) continue;
      mp->set_position(ref->T_world_cam() * (before.at(ref->id()) * mp->position()));
      ++stats.points_propagated;
    }
    map.UpdateNormalAndDepth(*mp);
  }
  return stats;
}

}  // namespace hsdslam::sparse
