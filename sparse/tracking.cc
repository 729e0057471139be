#include "sparse/tracking.h"

#include <algorithm>
#include <chrono>
#include <map>
#include <opencv2/calib3d.hpp>
#include <stdexcept>

#include "sparse/matcher.h"
#include "sparse/optimizer.h"

namespace hsdslam::sparse {

namespace {

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

std::string TrackingStateName(TrackingState s) {
  switch (s) {
    case TrackingState::kNotInitialized:
      return "NOT_INITIALIZED";
    case TrackingState::kOk:
      return "OK";
    case TrackingState::kRecentlyLost:
      return "RECENTLY_LOST";
    case TrackingState::kLost:
      return "LOST";
  }
  return "?";
}

std::string TrackingMethodName(TrackingMethod m) {
  switch (m) {
    case TrackingMethod::kNone:
      return "none";
    case TrackingMethod::kInit:
      return "init";
    case TrackingMethod::kMotionModel:
      return "motion";
    case TrackingMethod::kReferenceKeyFrame:
      return "reference";
    case TrackingMethod::kRelocalisation:
      return "relocalisation";
  }
  return "?";
}

void TrackingOptions::Check() const {
  if (!(fps > 0)) throw std::invalid_argument("tracking: fps must be > 0");
  if (init_min_keypoints < 10) throw std::invalid_argument("tracking: init_min_keypoints < 10");
  if (init_min_depth_points < 10) {
    throw std::invalid_argument("tracking: init_min_depth_points must be >= 10");
  }
  if (!(lost_timeout_s > 0)) throw std::invalid_argument("tracking: lost_timeout_s must be > 0");
  if (bow_levels_up < 0) throw std::invalid_argument("tracking: bow_levels_up must be >= 0");
  if (!(motion_model_radius > 0) || !(local_map_radius > 0)) {
    throw std::invalid_argument("tracking: search radii must be > 0");
  }
  if (max_local_keyframes < 1) throw std::invalid_argument("tracking: max_local_keyframes < 1");
}

Tracking::Tracking(const TrackingOptions& options, std::shared_ptr<const Vocabulary> vocabulary,
                   Map& map, KeyFrameDatabase& database, LocalMapping& local_mapping)
    : options_(options),
      vocabulary_(std::move(vocabulary)),
      map_(map),
      database_(database),
      local_mapping_(local_mapping) {
  options_.Check();
  if (!vocabulary_ || vocabulary_->Empty()) {
    throw std::invalid_argument("tracking: an empty vocabulary cannot index keyframes");
  }
}

TrackResult Tracking::Track(std::shared_ptr<Features> features, size_t index, double timestamp) {
  TrackResult result;
  const auto t0 = std::chrono::steady_clock::now();
  std::unique_lock<std::mutex> lock(map_.mutex());
  current_ = Frame(std::move(features), index, timestamp);

  if (state_ == TrackingState::kNotInitialized) {
    if (Initialize()) {
      state_ = TrackingState::kOk;
      result.method = TrackingMethod::kInit;
      result.new_keyframe = last_keyframe_;
      inliers_ = current_.NumMatched();
    }
  } else {
    bool ok = false;
    if (state_ == TrackingState::kOk) {
      const bool just_relocalised = last_reloc_frame_ && index < *last_reloc_frame_ + 2;
      if (velocity_ && !just_relocalised) {
        ok = TrackWithMotionModel();
        result.method = TrackingMethod::kMotionModel;
      }
      if (!ok) {
        ok = TrackReferenceKeyFrame();
        result.method = TrackingMethod::kReferenceKeyFrame;
      }
      if (!ok) {
        state_ = map_.NumKeyFrames() > 10 ? TrackingState::kRecentlyLost : TrackingState::kLost;
        time_lost_ = timestamp;
      }
    }
    if (!ok && state_ != TrackingState::kOk) {
      // Single map: keep relocalising instead of starting a new map.
      ok = Relocalize();
      result.method = TrackingMethod::kRelocalisation;
      if (!ok && state_ == TrackingState::kRecentlyLost &&
          timestamp - time_lost_ > options_.lost_timeout_s) {
        state_ = TrackingState::kLost;
      }
    }
    result.times.track_ms = MsSince(t0);
    const auto t1 = std::chrono::steady_clock::now();
    if (ok) ok = TrackLocalMap();
    result.times.local_map_ms = MsSince(t1);
    if (ok) {
      state_ = TrackingState::kOk;
    } else if (state_ == TrackingState::kOk) {
      state_ = map_.NumKeyFrames() > 10 ? TrackingState::kRecentlyLost : TrackingState::kLost;
      time_lost_ = timestamp;
    }
    if (!ok) result.method = TrackingMethod::kNone;

    if (ok) {
      velocity_.reset();
      if (has_last_ && last_.T_cam_world) {
        velocity_ = *current_.T_cam_world * last_.T_cam_world->Inverse();
      }
      const auto t2 = std::chrono::steady_clock::now();
      if (NeedNewKeyFrame()) result.new_keyframe = CreateNewKeyFrame();
      result.times.keyframe_ms = MsSince(t2);
      DiscardOutliers();
    } else {
      velocity_.reset();
      current_.T_cam_world.reset();
    }
  }
  if (result.method == TrackingMethod::kInit) result.times.track_ms = MsSince(t0);

  result.state = state_;
  const bool tracked = state_ == TrackingState::kOk && current_.T_cam_world.has_value();
  if (tracked) {
    result.T_world_cam = current_.T_cam_world->Inverse();
    result.inliers = inliers_;
    if (!current_.reference_kf) current_.reference_kf = reference_kf_;
    records_.push_back({index, timestamp, current_.reference_kf->id(),
                        *current_.T_cam_world * current_.reference_kf->T_world_cam(), false});
    last_ = current_;
    has_last_ = true;
  } else {
    has_last_ = false;
  }
  if (!tracked && !records_.empty()) {
    Record r = records_.back();
    r.index = index;
    r.timestamp = timestamp;
    r.lost = true;
    records_.push_back(r);
  }
  return result;
}

bool Tracking::Initialize() {
  const Features& f = current_.features();
  if (static_cast<int>(current_.N()) <= options_.init_min_keypoints) return false;
  int with_depth = 0;
  for (float d : f.depth) with_depth += d > 0 ? 1 : 0;
  if (with_depth < options_.init_min_depth_points) return false;
  current_.T_cam_world = geometry::SE3();
  current_.mutable_features().ComputeBow(*vocabulary_, options_.bow_levels_up);
  auto kf = std::make_shared<KeyFrame>(map_.NewKeyFrameId(), current_);
  map_.AddKeyFrame(kf);
  // Every keypoint with depth becomes a point (no ThDepth limit at
  // initialisation).
  for (size_t i = 0; i < current_.N(); ++i) {
    if (f.depth[i] > 0) current_.map_points[i] = CreatePoint(kf, i);
  }
  current_.reference_kf = kf;
  reference_kf_ = kf;
  last_keyframe_ = kf;
  last_keyframe_frame_ = current_.index;
  local_keyframes_ = {kf};
  local_points_ = map_.MapPoints();
  return true;
}

std::shared_ptr<MapPoint> Tracking::CreatePoint(const std::shared_ptr<KeyFrame>& kf, size_t i) {
  const Eigen::Vector3d x = kf->T_world_cam() * *kf->features().UnprojectCam(i);
  auto mp = std::make_shared<MapPoint>(map_.NewMapPointId(), x, kf->id());
  map_.AddObservation(mp, kf, static_cast<int>(i));
  map_.ComputeDistinctiveDescriptor(*mp);
  map_.UpdateNormalAndDepth(*mp);
  map_.AddMapPoint(mp);
  return mp;
}

int Tracking::DiscardOutliers() {
  int matches_map = 0;
  for (size_t i = 0; i < current_.N(); ++i) {
    auto& mp = current_.map_points[i];
    if (!mp) continue;
    if (current_.outlier[i]) {
      mp = nullptr;
      current_.outlier[i] = false;
    } else if (mp->NumObservations() > 0) {
      ++matches_map;
    }
  }
  return matches_map;
}

bool Tracking::TrackReferenceKeyFrame() {
  if (!reference_kf_ || reference_kf_->bad() || !has_last_ || !last_.T_cam_world) return false;
  current_.mutable_features().ComputeBow(*vocabulary_, options_.bow_levels_up);
  const Matcher matcher(0.7, true);
  std::vector<std::shared_ptr<MapPoint>> matches;
  const int n = matcher.SearchByBoW(*reference_kf_, current_, &matches);
  if (n < 15) return false;
  current_.map_points = matches;
  current_.outlier.assign(current_.N(), false);
  current_.T_cam_world = *last_.T_cam_world;
  OptimizePose(current_);
  return DiscardOutliers() >= 10;
}

bool Tracking::TrackWithMotionModel() {
  // Re-anchor the last frame on its reference keyframe, which BA may have moved.
  if (!records_.empty() && !records_.back().lost) {
    if (auto T_wc =
            map_.ResolveRelativePose(records_.back().reference_kf_id, records_.back().T_cam_ref)) {
      last_.T_cam_world = T_wc->Inverse();
    }
  }
  if (!has_last_ || !last_.T_cam_world || !velocity_) return false;
  current_.T_cam_world = *velocity_ * *last_.T_cam_world;
  const Matcher matcher(0.9, true);
  std::fill(current_.map_points.begin(), current_.map_points.end(), nullptr);
  int n = matcher.SearchByProjection(current_, last_, options_.motion_model_radius);
  if (n < 20) {
    std::fill(current_.map_points.begin(), current_.map_points.end(), nullptr);
    n = matcher.SearchByProjection(current_, last_, 2 * options_.motion_model_radius);
  }
  if (n < 20) return false;
  current_.outlier.assign(current_.N(), false);
  OptimizePose(current_);
  return DiscardOutliers() >= 10;
}

void Tracking::UpdateLocalKeyFrames() {
  std::map<uint64_t, int> votes;
  for (auto& mp : current_.map_points) {
    if (!mp) continue;
    if (mp->bad()) {
      mp = nullptr;
      continue;
    }
    for (const auto& [kf_id, idx] : mp->observations()) ++votes[kf_id];
  }
  if (votes.empty()) return;
  local_keyframes_.clear();
  int best_votes = 0;
  std::shared_ptr<KeyFrame> best;
  for (const auto& [kf_id, v] : votes) {
    auto kf = map_.GetKeyFrame(kf_id);
    if (!kf) continue;
    if (v > best_votes) {
      best_votes = v;
      best = kf;
    }
    kf->track_reference_for_frame = current_.index;
    local_keyframes_.push_back(kf);
  }
  // Extend with one new neighbour, child and parent of each voted keyframe (as ORB-SLAM3).
  const size_t voted = local_keyframes_.size();
  const auto max_kfs = static_cast<size_t>(options_.max_local_keyframes);
  auto try_add = [&](const std::shared_ptr<KeyFrame>& k) {
    if (!k || k->bad() || k->track_reference_for_frame == current_.index) return false;
    k->track_reference_for_frame = current_.index;
    local_keyframes_.push_back(k);
    return true;
  };
  for (size_t i = 0; i < voted && local_keyframes_.size() < max_kfs; ++i) {
    const auto kf = local_keyframes_[i];
    for (const auto& n : kf->BestCovisibles(10)) {
      if (try_add(n)) break;
    }
    for (const auto& c : kf->children()) {
      if (try_add(c)) break;
    }
    try_add(kf->parent());
  }
  if (best) {
    reference_kf_ = best;
    current_.reference_kf = best;
  }
}

void Tracking::UpdateLocalPoints() {
  local_points_.clear();
  for (const auto& kf : local_keyframes_) {
    for (const auto& mp : kf->map_points()) {
      if (!mp || mp->bad() || mp->track_reference_for_frame == current_.index) continue;
      mp->track_reference_for_frame = current_.index;
      local_points_.push_back(mp);
    }
  }
}

void Tracking::SearchLocalPoints() {
  for (auto& mp : current_.map_points) {
    if (!mp) continue;
    if (mp->bad()) {
      mp = nullptr;
      continue;
    }
    mp->IncreaseVisible();
    mp->last_frame_seen = current_.index;
  }
  const Calibration& c = current_.calib();
  const geometry::SE3& T_cw = *current_.T_cam_world;
  const Eigen::Vector3d center = T_cw.Inverse().Translation();
  std::vector<ProjectionCandidate> candidates;
  for (const auto& mp : local_points_) {
    if (mp->last_frame_seen == current_.index || mp->bad()) continue;
    // Frustum test.
    const Eigen::Vector3d p = T_cw * mp->position();
    if (p.z() <= 0) continue;
    const Eigen::Vector2d uv = c.Project(p);
    if (!c.InImage(uv.x(), uv.y())) continue;
    const Eigen::Vector3d po = mp->position() - center;
    const double dist = po.norm();
    if (dist < mp->min_distance() || dist > mp->max_distance()) continue;
    const double view_cos = po.dot(mp->normal()) / dist;
    if (view_cos < 0.5) continue;
    mp->IncreaseVisible();
    candidates.push_back(
        {mp, uv.x(), uv.y(), uv.x() - c.bf / p.z(), mp->PredictScale(dist, c), view_cos});
  }
  if (candidates.empty()) return;
  double th = options_.local_map_radius;
  if (last_reloc_frame_ && current_.index < *last_reloc_frame_ + 2) th = 5;
  if (state_ == TrackingState::kLost || state_ == TrackingState::kRecentlyLost) th = 15;
  const Matcher matcher(0.8, false);
  matcher.SearchByProjection(current_, candidates, th);
}

bool Tracking::TrackLocalMap() {
  UpdateLocalKeyFrames();
  UpdateLocalPoints();
  SearchLocalPoints();
  OptimizePose(current_);
  inliers_ = 0;
  for (size_t i = 0; i < current_.N(); ++i) {
    const auto& mp = current_.map_points[i];
    if (!mp || current_.outlier[i]) continue;
    mp->IncreaseFound();
    if (mp->NumObservations() > 0) ++inliers_;
  }
  const auto max_frames = static_cast<size_t>(options_.fps);
  if (last_reloc_frame_ && current_.index < *last_reloc_frame_ + max_frames && inliers_ < 50) {
    return false;
  }
  if (state_ == TrackingState::kRecentlyLost) return inliers_ > 10;
  return inliers_ >= 30;
}

bool Tracking::NeedNewKeyFrame() const {
  const size_t num_kfs = map_.NumKeyFrames();
  const auto max_frames = static_cast<size_t>(options_.fps);
  if (last_reloc_frame_ && current_.index < *last_reloc_frame_ + max_frames &&
      num_kfs > max_frames) {
    return false;
  }
  if (!reference_kf_) return false;
  const int min_obs = num_kfs <= 2 ? 2 : 3;
  const int ref_matches = reference_kf_->TrackedMapPoints(min_obs);
  const bool idle = local_mapping_.AcceptKeyFrames();
  const Features& f = current_.features();
  int tracked_close = 0, untracked_close = 0;
  for (size_t i = 0; i < current_.N(); ++i) {
    if (f.depth[i] > 0 && f.depth[i] < f.calib->th_depth) {
      if (current_.map_points[i] && !current_.outlier[i]) {
        ++tracked_close;
      } else {
        ++untracked_close;
      }
    }
  }
  const bool need_close = tracked_close < 100 && untracked_close > 70;
  const double th_ref_ratio = num_kfs < 2 ? 0.4 : 0.75;
  const bool c1a = current_.index >= last_keyframe_frame_ + max_frames;
  const bool c1b = idle;  // mMinFrames = 0
  const bool c1c = inliers_ < 0.25 * ref_matches || need_close;
  const bool c2 = (inliers_ < th_ref_ratio * ref_matches || need_close) && inliers_ > 15;
  if (!((c1a || c1b || c1c) && c2)) return false;
  if (idle) return true;
  local_mapping_.InterruptBA();
  return local_mapping_.KeyFramesInQueue() < 3;
}

std::shared_ptr<KeyFrame> Tracking::CreateNewKeyFrame() {
  // Outlier matches do not become observations.
  for (size_t i = 0; i < current_.N(); ++i) {
    if (current_.outlier[i]) current_.map_points[i] = nullptr;
  }
  current_.mutable_features().ComputeBow(*vocabulary_, options_.bow_levels_up);
  auto kf = std::make_shared<KeyFrame>(map_.NewKeyFrameId(), current_);
  map_.AddKeyFrame(kf);
  reference_kf_ = kf;
  current_.reference_kf = kf;

  // New points from the closest untracked keypoints with depth: all close ones, at least 100.
  const Features& f = current_.features();
  std::vector<std::pair<float, size_t>> by_depth;
  for (size_t i = 0; i < current_.N(); ++i) {
    if (f.depth[i] > 0) by_depth.emplace_back(f.depth[i], i);
  }
  std::sort(by_depth.begin(), by_depth.end());
  int num_points = 0;
  for (const auto& [d, i] : by_depth) {
    auto& mp = current_.map_points[i];
    if (mp && mp->NumObservations() < 1) mp = nullptr;
    if (!mp) {
      mp = CreatePoint(kf, i);
      kf->SetMapPoint(i, mp);
    }
    ++num_points;
    if (d > f.calib->th_depth && num_points > 100) break;
  }
  last_keyframe_ = kf;
  last_keyframe_frame_ = current_.index;
  return kf;
}

bool Tracking::Relocalize() {
  if (current_.N() == 0) return false;
  current_.mutable_features().ComputeBow(*vocabulary_, options_.bow_levels_up);
  const auto found = database_.Query(current_.features().bow, {}, 0.8);
  if (found.empty()) return false;
  // Score each candidate together with its best covisible neighbours; keep the strong groups.
  std::map<uint64_t, double> score_of;
  for (const auto& c : found) score_of[c.keyframe_id] = c.score;
  std::vector<std::pair<double, std::shared_ptr<KeyFrame>>> groups;
  double best_acc = 0;
  for (const auto& c : found) {
    auto kf = map_.GetKeyFrame(c.keyframe_id);
    if (!kf) continue;
    double acc = c.score, best = c.score;
    std::shared_ptr<KeyFrame> best_kf = kf;
    for (const auto& n : kf->BestCovisibles(10)) {
      auto it = score_of.find(n->id());
      if (it == score_of.end()) continue;
      acc += it->second;
      if (it->second > best) {
        best = it->second;
        best_kf = n;
      }
    }
    groups.emplace_back(acc, best_kf);
    best_acc = std::max(best_acc, acc);
  }
  std::vector<std::shared_ptr<KeyFrame>> candidates;
  std::set<uint64_t> seen;
  std::stable_sort(groups.begin(), groups.end(),
                   [](const auto& a, const auto& b) { return a.first > b.first; });
  for (const auto& [acc, kf] : groups) {
    if (acc > 0.75 * best_acc && seen.insert(kf->id()).second) candidates.push_back(kf);
  }

  const Matcher bow_matcher(0.75, true);
  const Matcher proj_matcher(0.9, true);
  const Calibration& c = current_.calib();
  const cv::Mat K = (cv::Mat_<double>(3, 3) << c.fx, 0, c.cx, 0, c.fy, c.cy, 0, 0, 1);
  const Features& f = current_.features();
  for (const auto& kf : candidates) {
    if (kf->bad()) continue;
    std::vector<std::shared_ptr<MapPoint>> matches;
    if (bow_matcher.SearchByBoW(*kf, current_, &matches) < 15) continue;
    std::vector<cv::Point3f> object;
    std::vector<cv::Point2f> image;
    std::vector<size_t> idx;
    for (size_t i = 0; i < matches.size(); ++i) {
      if (!matches[i] || matches[i]->bad()) continue;
      const Eigen::Vector3d& p = matches[i]->position();
      object.emplace_back(static_cast<float>(p.x()), static_cast<float>(p.y()),
                          static_cast<float>(p.z()));
      image.push_back(f.keys_un[i].pt);
      idx.push_back(i);
    }
    if (object.size() < 15) continue;
    cv::Mat rvec, tvec;
    std::vector<int> inliers;
    const bool solved = cv::solvePnPRansac(object, image, K, cv::Mat(), rvec, tvec, false, 300,
                                           2.5f, 0.99, inliers, cv::SOLVEPNP_EPNP);
    if (!solved || inliers.size() < 10) continue;
    cv::Mat R;
    cv::Rodrigues(rvec, R);
    Eigen::Matrix4d T = Eigen::Matrix4d::Identity();
    for (int r = 0; r < 3; ++r) {
      for (int k = 0; k < 3; ++k) T(r, k) = R.at<double>(r, k);
      T(r, 3) = tvec.at<double>(r);
    }
    current_.T_cam_world = geometry::SE3(T);
    std::fill(current_.map_points.begin(), current_.map_points.end(), nullptr);
    for (int in : inliers) {
      const size_t j = idx[static_cast<size_t>(in)];
      current_.map_points[j] = matches[j];
    }
    current_.outlier.assign(current_.N(), false);
    int good = OptimizePose(current_);
    if (good < 10) continue;
    DiscardOutliers();
    if (good < 50) {
      const auto found_set = [&] {
        std::set<std::shared_ptr<MapPoint>> s;
        for (const auto& mp : current_.map_points) {
          if (mp) s.insert(mp);
        }
        return s;
      };
      int additional = proj_matcher.SearchByProjection(current_, *kf, found_set(), 10, 100);
      if (additional + good >= 50) {
        good = OptimizePose(current_);
        if (good > 30 && good < 50) {
          additional = proj_matcher.SearchByProjection(current_, *kf, found_set(), 3, 64);
          if (good + additional >= 50) good = OptimizePose(current_);
        }
        DiscardOutliers();
      }
    }
    if (good >= 50) {
      last_reloc_frame_ = current_.index;
      reference_kf_ = kf;
      current_.reference_kf = kf;
      return true;
    }
  }
  current_.T_cam_world.reset();
  std::fill(current_.map_points.begin(), current_.map_points.end(), nullptr);
  return false;
}

}  // namespace hsdslam::sparse
