#include "sparse/local_mapping.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <set>
#include <stdexcept>

#include "sparse/matcher.h"
#include "sparse/optimizer.h"

namespace hsdslam::sparse {

void LocalMappingOptions::Check() const {
  if (triangulation_neighbours < 1) {
    throw std::invalid_argument("local mapping: triangulation_neighbours must be >= 1");
  }
  if (fuse_neighbours < 1)
    throw std::invalid_argument("local mapping: fuse_neighbours must be >= 1");
  ba.Check();
  if (staged && synchronous) {
    throw std::invalid_argument("local mapping: staged needs the mapping thread (not synchronous)");
  }
  if (staged && ba.max_time_s > 0) {
    throw std::invalid_argument(
        "local mapping: a BA time budget (ba.max_time_s) would make a staged (deterministic) run "
        "depend on timing");
  }
  if (!(redundancy_ratio > 0.0 && redundancy_ratio <= 1.0)) {
    throw std::invalid_argument("local mapping: redundancy_ratio must be in (0, 1]");
  }
  if (redundancy_observers < 1) {
    throw std::invalid_argument("local mapping: redundancy_observers must be >= 1");
  }
}

LocalMapping::LocalMapping(const LocalMappingOptions& options, Map& map, KeyFrameDatabase& database)
    : options_(options), map_(map), database_(database) {
  options_.Check();
  if (!options_.synchronous) thread_ = std::thread([this] { Run(); });
}

LocalMapping::~LocalMapping() { Shutdown(); }

void LocalMapping::SetKeyFrameObserver(KeyFrameObserver observer) {
  std::lock_guard<std::mutex> lock(queue_mutex_);
  observer_ = std::move(observer);
}

void LocalMapping::SetDetectionHooks(DetectionHooks hooks) {
  if (options_.staged) {
    throw std::logic_error("local mapping: detection beside the solve needs an unstaged schedule");
  }
  std::lock_guard<std::mutex> lock(queue_mutex_);
  hooks_ = std::move(hooks);
}

LocalMappingStats LocalMapping::Stats() const {
  std::lock_guard<std::mutex> lock(stats_mutex_);
  return stats_;
}

size_t LocalMapping::KeyFramesInQueue() const {
  std::lock_guard<std::mutex> lock(queue_mutex_);
  return queue_.size();
}

bool LocalMapping::HasNewKeyFrames() const { return KeyFramesInQueue() > 0; }

void LocalMapping::InsertKeyFrame(const std::shared_ptr<KeyFrame>& kf) {
  if (options_.synchronous) {
    Process(kf);
    return;
  }
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    queue_.push_back(kf);
    abort_ba_.store(true);
  }
  queue_cv_.notify_one();
}

void LocalMapping::WaitUntilIdle() {
  if (options_.synchronous) return;
  std::unique_lock<std::mutex> lock(queue_mutex_);
  apply_allowed_ = true;
  queue_cv_.notify_all();
  idle_cv_.wait(lock, [this] { return (queue_.empty() && !busy_) || stop_; });
  apply_allowed_ = false;
}

void LocalMapping::WaitUntilMapUpdated() {
  if (!options_.staged) {
    WaitUntilIdle();
    return;
  }
  std::unique_lock<std::mutex> lock(queue_mutex_);
  idle_cv_.wait(lock, [this] { return (queue_.empty() && (map_updated_ || !busy_)) || stop_; });
}

void LocalMapping::MarkMapUpdated() {
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    map_updated_ = true;
  }
  idle_cv_.notify_all();
}

void LocalMapping::WaitForApply() {
  if (!options_.staged) return;
  std::unique_lock<std::mutex> lock(queue_mutex_);
  queue_cv_.wait(lock, [this] { return apply_allowed_ || stop_; });
}

void LocalMapping::Shutdown() {
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    stop_ = true;
  }
  queue_cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void LocalMapping::Run() {
  for (;;) {
    std::shared_ptr<KeyFrame> kf;
    {
      std::unique_lock<std::mutex> lock(queue_mutex_);
      queue_cv_.wait(lock, [this] { return !queue_.empty() || stop_; });
      if (queue_.empty()) {
        idle_cv_.notify_all();
        return;  // stop requested and nothing left
      }
      kf = queue_.front();
      queue_.pop_front();
      busy_ = true;
      map_updated_ = false;
      accept_.store(false);
    }
    Process(kf);
    {
      std::lock_guard<std::mutex> lock(queue_mutex_);
      busy_ = false;
      if (queue_.empty()) accept_.store(true);
    }
    idle_cv_.notify_all();
  }
}

void LocalMapping::Process(const std::shared_ptr<KeyFrame>& kf) {
  using Clock = std::chrono::steady_clock;
  auto ms_since = [](Clock::time_point t) {
    return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
  };
  const auto t0 = Clock::now();
  accept_.store(false);
  ProcessNewKeyFrame(kf);
  MapPointCulling(kf);
  CreateNewMapPoints(kf);
  abort_ba_.store(false);
  if (!HasNewKeyFrames()) SearchInNeighbors(kf);
  // Staged mode: the BA's copy is taken with the other edits, before the caller goes on.
  const bool full = !HasNewKeyFrames();
  std::unique_ptr<LocalBAJob> job;
  LocalBAStats ba;
  bool run_ba = false;
  {
    std::lock_guard<std::mutex> lock(map_.mutex());
    run_ba = full && options_.local_ba && map_.NumKeyFrames() > 2;
  }
  if (run_ba) job = LocalBAJob::Build(kf, map_, options_.ba, &ba);
  const double edit_ms = ms_since(t0);
  MarkMapUpdated();
  DetectionHooks hooks;
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    hooks = hooks_;
  }
  if (hooks.begin) hooks.begin(kf);
  const auto t_ba = Clock::now();
  if (job) job->Solve(&abort_ba_);
  const double ba_ms = ms_since(t_ba);
  if (hooks.wait) hooks.wait();
  WaitForApply();
  const auto t_apply = Clock::now();
  if (job) ba = job->Apply(map_);
  if (full && options_.keyframe_culling) KeyFrameCulling(kf);
  HandOver(kf);
  if (options_.synchronous) accept_.store(true);
  RecordStats(ba, edit_ms, ba_ms, ms_since(t_apply), ms_since(t0));
}

void LocalMapping::RecordStats(const LocalBAStats& ba, double edit_ms, double ba_ms,
                               double apply_ms, double total_ms) {
  std::lock_guard<std::mutex> lock(stats_mutex_);
  stats_.local_ba_runs += ba.ran ? 1 : 0;
  stats_.local_ba_aborted += ba.aborted ? 1 : 0;
  stats_.max_ba_keyframes = std::max(stats_.max_ba_keyframes, ba.keyframes);
  stats_.max_ba_fixed_keyframes = std::max(stats_.max_ba_fixed_keyframes, ba.fixed_keyframes);
  stats_.max_ba_observations = std::max(stats_.max_ba_observations, ba.observations);
  stats_.edit_ms += edit_ms;
  stats_.ba_ms += ba_ms;
  stats_.apply_ms += apply_ms;
  ++stats_.keyframes_processed;
  stats_.last_process_ms = total_ms;
}

// The keyframe goes into the recognition database and on to the observer (the loop closer).
void LocalMapping::HandOver(const std::shared_ptr<KeyFrame>& kf) {
  bool bad = false;
  {
    std::lock_guard<std::mutex> lock(map_.mutex());
    bad = kf->bad();
    if (!bad) database_.Add(kf->id(), kf->features().bow);
  }
  KeyFrameObserver observer;
  bool early = false;
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    observer = observer_;
    early = static_cast<bool>(hooks_.begin);
  }
  if (observer && (!bad || early)) observer(kf);
}

void LocalMapping::ProcessNewKeyFrame(const std::shared_ptr<KeyFrame>& kf) {
  std::lock_guard<std::mutex> lock(map_.mutex());
  for (size_t i = 0; i < kf->N(); ++i) {
    auto mp = kf->map_point(i);
    if (!mp) continue;
    if (mp->bad()) {
      kf->SetMapPoint(i, nullptr);
      continue;
    }
    if (!mp->IndexIn(kf->id())) {
      map_.AddObservation(mp, kf, static_cast<int>(i));
      map_.UpdateNormalAndDepth(*mp);
      map_.ComputeDistinctiveDescriptor(*mp);
    } else if (mp->first_kf_id() == kf->id()) {
      recent_points_.push_back(mp);  // created by the tracker for this keyframe
    }
  }
  map_.UpdateConnections(kf);
}

void LocalMapping::MapPointCulling(const std::shared_ptr<KeyFrame>& kf) {
  std::lock_guard<std::mutex> lock(map_.mutex());
  constexpr int kThObs = 3;  // RGB-D observations count twice
  size_t culled = 0;
  for (auto it = recent_points_.begin(); it != recent_points_.end();) {
    const auto& mp = *it;
    const uint64_t age = kf->id() - mp->first_kf_id();
    if (mp->bad()) {
      it = recent_points_.erase(it);
    } else if (mp->FoundRatio() < 0.25) {
      map_.SetBad(mp);
      ++culled;
      it = recent_points_.erase(it);
    } else if (age >= 2 && mp->NumObservations() <= kThObs) {
      map_.SetBad(mp);
      ++culled;
      it = recent_points_.erase(it);
    } else if (age >= 3) {
      it = recent_points_.erase(it);
    } else {
      ++it;
    }
  }
  std::lock_guard<std::mutex> slock(stats_mutex_);
  stats_.points_culled += culled;
}

void LocalMapping::CreateNewMapPoints(const std::shared_ptr<KeyFrame>& kf) {
  const Matcher matcher(0.6, false);
  std::vector<std::shared_ptr<KeyFrame>> neighbours;
  {
    std::lock_guard<std::mutex> lock(map_.mutex());
    neighbours = kf->BestCovisibles(static_cast<size_t>(options_.triangulation_neighbours));
  }
  const Calibration& c = kf->calib();
  const double ratio_factor = 1.5 * c.scale_factor;
  size_t created = 0;
  for (size_t n = 0; n < neighbours.size(); ++n) {
    if (n > 0 && HasNewKeyFrames()) break;
    std::lock_guard<std::mutex> lock(map_.mutex());
    const auto& kf2 = neighbours[n];
    if (kf2->bad()) continue;
    const Eigen::Vector3d o1 = kf->CameraCenter(), o2 = kf2->CameraCenter();
    if ((o2 - o1).norm() < c.baseline) continue;
    std::vector<std::pair<int, int>> pairs;
    matcher.SearchForTriangulation(*kf, *kf2, &pairs);

    const geometry::SE3& T1 = kf->T_cam_world();
    const geometry::SE3& T2 = kf2->T_cam_world();
    const Eigen::Matrix<double, 3, 4> P1 = T1.Matrix34(), P2 = T2.Matrix34();
    const Eigen::Matrix3d Rwc1 = T1.RotationMatrix().transpose();
    const Eigen::Matrix3d Rwc2 = T2.RotationMatrix().transpose();
    const Features& f1 = kf->features();
    const Features& f2 = kf2->features();
    for (const auto& [i1, i2] : pairs) {
      const cv::KeyPoint& kp1 = f1.keys_un[i1];
      const cv::KeyPoint& kp2 = f2.keys_un[i2];
      const bool stereo1 = f1.u_right[i1] >= 0, stereo2 = f2.u_right[i2] >= 0;
      const Eigen::Vector3d xn1((kp1.pt.x - c.cx) / c.fx, (kp1.pt.y - c.cy) / c.fy, 1.0);
      const Eigen::Vector3d xn2((kp2.pt.x - c.cx) / c.fx, (kp2.pt.y - c.cy) / c.fy, 1.0);
      const Eigen::Vector3d ray1 = Rwc1 * xn1, ray2 = Rwc2 * xn2;
      const double cos_rays = ray1.dot(ray2) / (ray1.norm() * ray2.norm());
      double cos_stereo1 = 2.0, cos_stereo2 = 2.0;
      if (stereo1) cos_stereo1 = std::cos(2.0 * std::atan2(c.baseline / 2.0, f1.depth[i1]));
      if (stereo2) cos_stereo2 = std::cos(2.0 * std::atan2(c.baseline / 2.0, f2.depth[i2]));
      const double cos_stereo = std::min(cos_stereo1, cos_stereo2);

      Eigen::Vector3d x;
      if (cos_rays < cos_stereo && cos_rays > 0 && (stereo1 || stereo2 || cos_rays < 0.9998)) {
        // Linear triangulation (DLT) in normalised coordinates.
        Eigen::Matrix4d A;
        A.row(0) = xn1.x() * P1.row(2) - P1.row(0);
        A.row(1) = xn1.y() * P1.row(2) - P1.row(1);
        A.row(2) = xn2.x() * P2.row(2) - P2.row(0);
        A.row(3) = xn2.y() * P2.row(2) - P2.row(1);
        Eigen::JacobiSVD<Eigen::Matrix4d> svd(A, Eigen::ComputeFullV);
        const Eigen::Vector4d h = svd.matrixV().col(3);
        if (std::abs(h(3)) < 1e-12) continue;
        x = h.head<3>() / h(3);
      } else if (stereo1 && cos_stereo1 < cos_stereo2) {
        x = kf->T_world_cam() * *f1.UnprojectCam(i1);
      } else if (stereo2 && cos_stereo2 < cos_stereo1) {
        x = kf2->T_world_cam() * *f2.UnprojectCam(i2);
      } else {
        continue;  // no parallax and no depth
      }
      if (!x.allFinite()) continue;
      // Positive depth and reprojection error within the chi-square bounds in both views.
      auto check = [&](const geometry::SE3& T, const Features& f, int i) {
        const Eigen::Vector3d p = T * x;
        if (p.z() <= 0) return false;
        const cv::KeyPoint& kp = f.keys_un[i];
        const double sigma2 = c.level_sigma2[kp.octave];
        const Eigen::Vector2d uv = c.Project(p);
        const double ex = uv.x() - kp.pt.x, ey = uv.y() - kp.pt.y;
        if (f.u_right[i] < 0) return ex * ex + ey * ey <= 5.991 * sigma2;
        const double er = uv.x() - c.bf / p.z() - f.u_right[i];
        return ex * ex + ey * ey + er * er <= 7.8 * sigma2;
      };
      if (!check(T1, f1, i1) || !check(T2, f2, i2)) continue;
      const double dist1 = (x - o1).norm(), dist2 = (x - o2).norm();
      if (dist1 == 0 || dist2 == 0) continue;
      const double ratio_dist = dist2 / dist1;
      const double ratio_octave = c.scale_factors[kp1.octave] / c.scale_factors[kp2.octave];
      if (ratio_dist * ratio_factor < ratio_octave || ratio_dist > ratio_octave * ratio_factor) {
        continue;
      }
      auto mp = std::make_shared<MapPoint>(map_.NewMapPointId(), x, kf->id());
      map_.AddObservation(mp, kf, i1);
      map_.AddObservation(mp, kf2, i2);
      map_.ComputeDistinctiveDescriptor(*mp);
      map_.UpdateNormalAndDepth(*mp);
      map_.AddMapPoint(mp);
      recent_points_.push_back(mp);
      ++created;
    }
  }
  std::lock_guard<std::mutex> slock(stats_mutex_);
  stats_.points_triangulated += created;
}

void LocalMapping::SearchInNeighbors(const std::shared_ptr<KeyFrame>& kf) {
  std::lock_guard<std::mutex> lock(map_.mutex());
  if (kf->bad()) return;
  std::vector<std::shared_ptr<KeyFrame>> targets;
  for (const auto& n : kf->BestCovisibles(static_cast<size_t>(options_.fuse_neighbours))) {
    if (n->fuse_target_for_kf == kf->id()) continue;
    n->fuse_target_for_kf = kf->id();
    targets.push_back(n);
  }
  const size_t first_ring = targets.size();
  for (size_t t = 0; t < first_ring; ++t) {
    for (const auto& n2 : targets[t]->BestCovisibles(20)) {
      if (n2->fuse_target_for_kf == kf->id() || n2->id() == kf->id()) continue;
      n2->fuse_target_for_kf = kf->id();
      targets.push_back(n2);
    }
  }
  const Matcher matcher;
  size_t fused = 0;
  std::vector<std::shared_ptr<MapPoint>> own;
  for (const auto& mp : kf->map_points()) {
    if (mp && !mp->bad()) own.push_back(mp);
  }
  for (const auto& t : targets) fused += static_cast<size_t>(matcher.Fuse(t, own, map_));

  std::vector<std::shared_ptr<MapPoint>> candidates;
  for (const auto& t : targets) {
    for (const auto& mp : t->map_points()) {
      if (!mp || mp->bad() || mp->fuse_candidate_for_kf == kf->id()) continue;
      mp->fuse_candidate_for_kf = kf->id();
      candidates.push_back(mp);
    }
  }
  fused += static_cast<size_t>(matcher.Fuse(kf, candidates, map_));

  for (const auto& mp : kf->map_points()) {
    if (!mp || mp->bad()) continue;
    map_.ComputeDistinctiveDescriptor(*mp);
    map_.UpdateNormalAndDepth(*mp);
  }
  map_.UpdateConnections(kf);
  std::lock_guard<std::mutex> slock(stats_mutex_);
  stats_.points_fused += fused;
}

void LocalMapping::KeyFrameCulling(const std::shared_ptr<KeyFrame>& kf) {
  std::lock_guard<std::mutex> lock(map_.mutex());
  if (kf->bad()) return;
  const auto first_id = map_.InitialKeyFrameId();
  const double th_depth = kf->calib().th_depth;
  size_t checked = 0, culled = 0;
  for (const auto& cand : kf->Covisibles()) {
    if (++checked > (abort_ba_.load() ? 20u : 100u)) break;
    if (cand->bad() || cand->id() == first_id) continue;
    const Features& f = cand->features();
    int num_points = 0, redundant = 0;
    for (size_t i = 0; i < cand->N(); ++i) {
      const auto& mp = cand->map_point(i);
      if (!mp || mp->bad()) continue;
      // Only close points count (far ones are weakly constrained).
      if (f.depth[i] > th_depth || f.depth[i] < 0) continue;
      ++num_points;
      if (mp->NumObservations() <= options_.redundancy_observers) continue;
      const int level = f.keys_un[i].octave;
      int observers = 0;
      for (const auto& [id, idx] : mp->observations()) {
        if (id == cand->id()) continue;
        auto other = map_.GetKeyFrame(id);
        if (!other) continue;
        if (other->features().keys_un[idx].octave <= level + 1) {
          if (++observers > options_.redundancy_observers) break;
        }
      }
      if (observers > options_.redundancy_observers) ++redundant;
    }
    if (num_points > 0 && redundant > options_.redundancy_ratio * num_points) {
      map_.SetBad(cand);
      database_.Erase(cand->id());
      ++culled;
    }
  }
  std::lock_guard<std::mutex> slock(stats_mutex_);
  stats_.keyframes_culled += culled;
}

}  // namespace hsdslam::sparse
