#include "sparse/map.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace hsdslam::sparse {

std::optional<int> MapPoint::IndexIn(uint64_t kf_id) const {
  auto it = observations_.find(kf_id);
  if (it == observations_.end()) return std::nullopt;
  return it->second;
}

int MapPoint::PredictScale(double distance, const Calibration& calib) const {
  const double ratio = max_distance_ / distance;
  int level = static_cast<int>(std::ceil(std::log(ratio) / calib.log_scale_factor));
  return std::clamp(level, 0, calib.num_levels - 1);
}

KeyFrame::KeyFrame(uint64_t id, const Frame& frame)
    : id_(id),
      frame_index_(frame.index),
      timestamp_(frame.timestamp),
      features_(frame.shared_features()),
      map_points_(frame.map_points) {
  SetPose(frame.T_cam_world.value_or(geometry::SE3()));
}

int KeyFrame::TrackedMapPoints(int min_obs) const {
  int n = 0;
  for (const auto& mp : map_points_) {
    if (!mp || mp->bad()) continue;
    if (min_obs > 0 && mp->NumObservations() < min_obs) continue;
    ++n;
  }
  return n;
}

std::set<std::shared_ptr<MapPoint>> KeyFrame::MapPointSet() const {
  std::set<std::shared_ptr<MapPoint>> out;
  for (const auto& mp : map_points_) {
    if (mp && !mp->bad()) out.insert(mp);
  }
  return out;
}

double KeyFrame::SceneMedianDepth() const {
  std::vector<double> z;
  for (const auto& mp : map_points_) {
    if (mp && !mp->bad()) z.push_back((T_cam_world_ * mp->position()).z());
  }
  if (z.empty()) return 0.0;
  std::nth_element(z.begin(), z.begin() + z.size() / 2, z.end());
  return z[z.size() / 2];
}

std::vector<std::shared_ptr<KeyFrame>> KeyFrame::BestCovisibles(size_t n) const {
  std::vector<std::shared_ptr<KeyFrame>> out;
  for (const auto& [w, wk] : ordered_) {
    if (out.size() >= n) break;
    auto kf = wk.lock();
    if (kf && !kf->bad()) out.push_back(std::move(kf));
  }
  return out;
}

std::vector<std::shared_ptr<KeyFrame>> KeyFrame::CovisiblesByWeight(int min_weight) const {
  std::vector<std::shared_ptr<KeyFrame>> out;
  for (const auto& [w, wk] : ordered_) {
    if (w < min_weight) break;
    auto kf = wk.lock();
    if (kf && !kf->bad()) out.push_back(std::move(kf));
  }
  return out;
}

int KeyFrame::Weight(uint64_t other_id) const {
  auto it = weights_.find(other_id);
  return it == weights_.end() ? 0 : it->second;
}

std::vector<std::shared_ptr<KeyFrame>> KeyFrame::children() const {
  std::vector<std::shared_ptr<KeyFrame>> out;
  for (const auto& [id, wk] : children_) {
    if (auto kf = wk.lock(); kf && !kf->bad()) out.push_back(std::move(kf));
  }
  return out;
}

void Map::AddKeyFrame(const std::shared_ptr<KeyFrame>& kf) {
  if (!initial_kf_id_) initial_kf_id_ = kf->id();
  keyframes_[kf->id()] = kf;
}

void Map::AddMapPoint(const std::shared_ptr<MapPoint>& mp) { map_points_[mp->id()] = mp; }

std::shared_ptr<KeyFrame> Map::GetKeyFrame(uint64_t id) const {
  auto it = keyframes_.find(id);
  return it == keyframes_.end() ? nullptr : it->second;
}

std::vector<std::shared_ptr<KeyFrame>> Map::KeyFrames() const {
  std::vector<std::shared_ptr<KeyFrame>> out;
  out.reserve(keyframes_.size());
  for (const auto& [id, kf] : keyframes_) out.push_back(kf);
  return out;
}

std::vector<std::shared_ptr<MapPoint>> Map::MapPoints() const {
  std::vector<std::shared_ptr<MapPoint>> out;
  out.reserve(map_points_.size());
  for (const auto& [id, mp] : map_points_) out.push_back(mp);
  return out;
}

void Map::Clear() {
  keyframes_.clear();
  map_points_.clear();
  erased_keyframes_.clear();
  initial_kf_id_.reset();
}

void Map::AddObservation(const std::shared_ptr<MapPoint>& mp, const std::shared_ptr<KeyFrame>& kf,
                         int idx) {
  if (mp->observations_.count(kf->id()) != 0) return;
  mp->observations_[kf->id()] = idx;
  mp->num_obs_ += kf->features().u_right[idx] >= 0 ? 2 : 1;
  kf->SetMapPoint(idx, mp);
}

void Map::EraseObservation(const std::shared_ptr<MapPoint>& mp, uint64_t kf_id) {
  auto it = mp->observations_.find(kf_id);
  if (it == mp->observations_.end()) return;
  const int idx = it->second;
  auto kf = GetKeyFrame(kf_id);
  if (kf) {
    mp->num_obs_ -= kf->features().u_right[idx] >= 0 ? 2 : 1;
    if (kf->map_point(idx) == mp) kf->SetMapPoint(idx, nullptr);
  } else {
    mp->num_obs_ -= 1;
  }
  mp->observations_.erase(it);
  if (mp->reference_kf_id_ == kf_id && !mp->observations_.empty()) {
    mp->reference_kf_id_ = mp->observations_.begin()->first;
  }
  if (mp->num_obs_ <= 2) SetBad(mp);
}

void Map::SetBad(const std::shared_ptr<MapPoint>& mp) {
  if (mp->bad_) return;
  mp->bad_ = true;
  for (const auto& [kf_id, idx] : mp->observations_) {
    if (auto kf = GetKeyFrame(kf_id); kf && kf->map_point(idx) == mp) kf->SetMapPoint(idx, nullptr);
  }
  mp->observations_.clear();
  mp->num_obs_ = 0;
  map_points_.erase(mp->id());
}

void Map::Replace(const std::shared_ptr<MapPoint>& mp, const std::shared_ptr<MapPoint>& by) {
  if (mp == by || mp->bad_ || by->bad_) return;
  const auto obs = mp->observations_;
  mp->observations_.clear();
  mp->bad_ = true;
  mp->replaced_ = by;
  for (const auto& [kf_id, idx] : obs) {
    auto kf = GetKeyFrame(kf_id);
    if (!kf) continue;
    if (by->observations_.count(kf_id) == 0) {
      kf->SetMapPoint(idx, nullptr);
      AddObservation(by, kf, idx);
    } else if (kf->map_point(idx) == mp) {
      kf->SetMapPoint(idx, nullptr);
    }
  }
  by->found_ += mp->found_;
  by->visible_ += mp->visible_;
  ComputeDistinctiveDescriptor(*by);
  map_points_.erase(mp->id());
}

void Map::UpdateNormalAndDepth(MapPoint& mp) const {
  if (mp.bad_ || mp.observations_.empty()) return;
  Eigen::Vector3d normal = Eigen::Vector3d::Zero();
  int n = 0;
  for (const auto& [kf_id, idx] : mp.observations_) {
    auto kf = GetKeyFrame(kf_id);
    if (!kf) continue;
    const Eigen::Vector3d d = mp.position_ - kf->CameraCenter();
    if (d.norm() > 0) normal += d.normalized();
    ++n;
  }
  auto ref = GetKeyFrame(mp.reference_kf_id_);
  if (!ref || n == 0) return;
  const auto ref_idx = mp.IndexIn(ref->id());
  if (!ref_idx) return;
  const double dist = (mp.position_ - ref->CameraCenter()).norm();
  const Calibration& c = ref->calib();
  const int level = ref->features().keys_un[*ref_idx].octave;
  mp.max_distance_ = dist * c.scale_factors[level];
  mp.min_distance_ = mp.max_distance_ / c.scale_factors[c.num_levels - 1];
  if (normal.norm() > 0) mp.normal_ = normal.normalized();
}

void Map::ComputeDistinctiveDescriptor(MapPoint& mp) const {
  std::vector<const uint8_t*> descs;
  for (const auto& [kf_id, idx] : mp.observations_) {
    if (auto kf = GetKeyFrame(kf_id)) descs.push_back(kf->features().Descriptor(idx));
  }
  if (descs.empty()) return;
  const size_t n = descs.size();
  std::vector<int> dist(n * n, 0);
  for (size_t i = 0; i < n; ++i) {
    for (size_t j = i + 1; j < n; ++j) {
      dist[i * n + j] = dist[j * n + i] = HammingDistance(descs[i], descs[j]);
    }
  }
  // The descriptor with the least median distance to the others represents the point.
  int best_median = std::numeric_limits<int>::max();
  size_t best = 0;
  for (size_t i = 0; i < n; ++i) {
    std::vector<int> row(dist.begin() + static_cast<long>(i * n),
                         dist.begin() + static_cast<long>((i + 1) * n));
    std::sort(row.begin(), row.end());
    const int median = row[(n - 1) / 2];
    if (median < best_median) {
      best_median = median;
      best = i;
    }
  }
  mp.descriptor_ = cv::Mat(1, 32, CV_8UC1);
  std::copy(descs[best], descs[best] + 32, mp.descriptor_.ptr<uint8_t>());
}

void Map::AddConnection(KeyFrame& kf, const std::shared_ptr<KeyFrame>& other, int weight) {
  kf.weights_[other->id()] = weight;
  bool found = false;
  for (auto& [w, wk] : kf.ordered_) {
    if (auto o = wk.lock(); o && o->id() == other->id()) {
      w = weight;
      found = true;
    }
  }
  if (!found) kf.ordered_.emplace_back(weight, other);
  SortConnections(kf);
}

void Map::EraseConnection(KeyFrame& kf, uint64_t other_id) {
  kf.weights_.erase(other_id);
  std::erase_if(kf.ordered_, [&](const auto& e) {
    auto o = e.second.lock();
    return !o || o->id() == other_id;
  });
}

void Map::SortConnections(KeyFrame& kf) {
  std::erase_if(kf.ordered_, [](const auto& e) { return e.second.expired(); });
  std::stable_sort(kf.ordered_.begin(), kf.ordered_.end(), [](const auto& a, const auto& b) {
    if (a.first != b.first) return a.first > b.first;
    return a.second.lock()->id() < b.second.lock()->id();  // deterministic ties
  });
}

void Map::UpdateConnections(const std::shared_ptr<KeyFrame>& kf) {
  std::map<uint64_t, int> counter;
  for (const auto& mp : kf->map_points_) {
    if (!mp || mp->bad()) continue;
    for (const auto& [other_id, idx] : mp->observations_) {
      if (other_id != kf->id()) ++counter[other_id];
    }
  }
  if (counter.empty()) return;
  int max_weight = 0;
  std::shared_ptr<KeyFrame> best;
  kf->weights_.clear();
  kf->ordered_.clear();
  for (const auto& [other_id, w] : counter) {
    auto other = GetKeyFrame(other_id);
    if (!other) continue;
    if (w > max_weight) {
      max_weight = w;
      best = other;
    }
    if (w >= kCovisibilityThreshold) {
      kf->weights_[other_id] = w;
      kf->ordered_.emplace_back(w, other);
      AddConnection(*other, kf, w);
    }
  }
  if (!best) return;
  if (kf->ordered_.empty()) {
    // Nothing reaches the threshold: keep the strongest link so the graph stays connected.
    kf->weights_[best->id()] = max_weight;
    kf->ordered_.emplace_back(max_weight, best);
    AddConnection(*best, kf, max_weight);
  }
  SortConnections(*kf);
  if (kf->first_connection_ && kf->id() != initial_kf_id_) {
    auto parent = kf->ordered_.front().second.lock();
    kf->parent_ = parent;
    parent->children_[kf->id()] = kf;
    kf->first_connection_ = false;
  }
}

void Map::SetBad(const std::shared_ptr<KeyFrame>& kf) {
  if (kf->bad_ || kf->id() == initial_kf_id_) return;
  for (const auto& [w, wk] : kf->ordered_) {
    if (auto o = wk.lock()) EraseConnection(*o, kf->id());
  }
  for (size_t i = 0; i < kf->map_points_.size(); ++i) {
    if (auto mp = kf->map_points_[i]) EraseObservation(mp, kf->id());
  }
  kf->weights_.clear();
  kf->ordered_.clear();

  // Re-attach the children to the parent or to a sibling they share most points with.
  auto parent = kf->parent();
  std::vector<std::shared_ptr<KeyFrame>> children = kf->children();
  std::set<uint64_t> candidate_ids;
  std::vector<std::shared_ptr<KeyFrame>> candidates;
  if (parent) {
    candidates.push_back(parent);
    candidate_ids.insert(parent->id());
  }
  while (!children.empty()) {
    int best_w = -1;
    size_t best_child = 0;
    std::shared_ptr<KeyFrame> best_parent;
    for (size_t c = 0; c < children.size(); ++c) {
      for (const auto& cand : candidates) {
        const int w = children[c]->Weight(cand->id());
        if (w > best_w) {
          best_w = w;
          best_child = c;
          best_parent = cand;
        }
      }
    }
    if (!best_parent || best_w <= 0) break;
    auto child = children[best_child];
    child->parent_ = best_parent;
    best_parent->children_[child->id()] = child;
    candidates.push_back(child);
    children.erase(children.begin() + static_cast<long>(best_child));
  }
  for (const auto& child : children) {
    if (!parent) continue;
    child->parent_ = parent;
    parent->children_[child->id()] = child;
  }
  if (parent) {
    parent->children_.erase(kf->id());
    erased_keyframes_[kf->id()] =
        ErasedKeyFrame{parent->id(), kf->T_cam_world() * parent->T_world_cam()};
  }
  kf->children_.clear();
  kf->bad_ = true;
  keyframes_.erase(kf->id());
}

std::optional<geometry::SE3> Map::ResolveRelativePose(uint64_t ref_id,
                                                      const geometry::SE3& T_cam_ref) const {
  geometry::SE3 T = T_cam_ref;
  for (size_t guard = 0; guard <= erased_keyframes_.size(); ++guard) {
    if (auto kf = GetKeyFrame(ref_id)) return (T * kf->T_cam_world()).Inverse();
    auto it = erased_keyframes_.find(ref_id);
    if (it == erased_keyframes_.end()) return std::nullopt;
    T = T * it->second.T_cam_parent;
    ref_id = it->second.parent_id;
  }
  return std::nullopt;
}

}  // namespace hsdslam::sparse
