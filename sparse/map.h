// The sparse map: keyframes, map points, the covisibility graph and the spanning tree.
//
// Concurrency: one coarse mutex (Map::mutex()) guards every keyframe and map point. Tracking holds
// it while it matches and optimises a frame, local mapping while it changes the map; the expensive
// solves of local BA run outside it on copies. Objects refer to each other by shared_ptr in one
// direction only (keyframe -> its points); points name their observers by keyframe id and keyframes
// name neighbours by weak_ptr, so nothing forms an ownership cycle.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <optional>
#include <set>
#include <unordered_map>
#include <vector>

#include "geometry/se3.h"
#include "sparse/frame.h"

namespace hsdslam::sparse {

inline constexpr int kCovisibilityThreshold = 15;

class MapPoint {
 public:
  MapPoint(uint64_t id, const Eigen::Vector3d& position, uint64_t reference_kf_id)
      : id_(id),
        position_(position),
        reference_kf_id_(reference_kf_id),
        first_kf_id_(reference_kf_id) {}

  uint64_t id() const { return id_; }
  const Eigen::Vector3d& position() const { return position_; }
  void set_position(const Eigen::Vector3d& p) { position_ = p; }

  // Observations: keyframe id -> keypoint index. RGB-D observations count twice (ORB-SLAM).
  const std::map<uint64_t, int>& observations() const { return observations_; }
  int NumObservations() const { return num_obs_; }
  std::optional<int> IndexIn(uint64_t kf_id) const;

  const Eigen::Vector3d& normal() const { return normal_; }
  double min_distance() const { return 0.8 * min_distance_; }
  double max_distance() const { return 1.2 * max_distance_; }
  const cv::Mat& descriptor() const { return descriptor_; }
  uint64_t reference_kf_id() const { return reference_kf_id_; }
  uint64_t first_kf_id() const { return first_kf_id_; }
  // Predicted pyramid level for a camera at `distance` (scale-invariance range).
  int PredictScale(double distance, const Calibration& calib) const;

  bool bad() const { return bad_; }
  std::shared_ptr<MapPoint> replaced_by() const { return replaced_.lock(); }

  // Tracking statistics for culling: visible = predicted in a frustum, found = matched.
  void IncreaseVisible(int n = 1) { visible_ += n; }
  void IncreaseFound(int n = 1) { found_ += n; }
  double FoundRatio() const { return visible_ > 0 ? static_cast<double>(found_) / visible_ : 0.0; }

  // Per-frame scratch of the tracker (avoids adding a point twice to the local map).
  size_t track_reference_for_frame = static_cast<size_t>(-1);
  size_t last_frame_seen = static_cast<size_t>(-1);
  // Scratch of local BA / fusion bookkeeping.
  uint64_t ba_local_for_kf = static_cast<uint64_t>(-1);
  uint64_t fuse_candidate_for_kf = static_cast<uint64_t>(-1);

 private:
  friend class Map;
  friend struct MapCodec;  // sparse/map_io.cc
  uint64_t id_;
  Eigen::Vector3d position_;
  std::map<uint64_t, int> observations_;
  int num_obs_ = 0;
  Eigen::Vector3d normal_ = Eigen::Vector3d::Zero();
  double min_distance_ = 0.0, max_distance_ = 0.0;
  cv::Mat descriptor_;
  uint64_t reference_kf_id_;
  uint64_t first_kf_id_;
  int visible_ = 1, found_ = 1;
  bool bad_ = false;
  std::weak_ptr<MapPoint> replaced_;
};

class KeyFrame {
 public:
  KeyFrame(uint64_t id, const Frame& frame);

  uint64_t id() const { return id_; }
  size_t frame_index() const { return frame_index_; }
  double timestamp() const { return timestamp_; }
  const Features& features() const { return *features_; }
  const Calibration& calib() const { return *features_->calib; }
  size_t N() const { return features_->N(); }

  // ORB-SLAM keeps world->camera internally; T_world_cam() is the public view.
  const geometry::SE3& T_cam_world() const { return T_cam_world_; }
  geometry::SE3 T_world_cam() const { return T_world_cam_; }
  void SetPose(const geometry::SE3& T_cam_world) {
    T_cam_world_ = T_cam_world;
    T_world_cam_ = T_cam_world.Inverse();
  }
  Eigen::Vector3d CameraCenter() const { return T_world_cam_.Translation(); }

  // Matched map points per keypoint (null = none).
  const std::vector<std::shared_ptr<MapPoint>>& map_points() const { return map_points_; }
  std::shared_ptr<MapPoint> map_point(size_t i) const { return map_points_[i]; }
  void SetMapPoint(size_t i, std::shared_ptr<MapPoint> mp) { map_points_[i] = std::move(mp); }
  // Points that are valid (not bad); with min_obs > 0 only those with that many observations.
  int TrackedMapPoints(int min_obs) const;
  std::set<std::shared_ptr<MapPoint>> MapPointSet() const;
  // Median depth of the keyframe's points in its camera.
  double SceneMedianDepth() const;

  // Covisibility graph, ordered by weight (descending).
  std::vector<std::shared_ptr<KeyFrame>> BestCovisibles(size_t n) const;
  std::vector<std::shared_ptr<KeyFrame>> Covisibles() const { return BestCovisibles(SIZE_MAX); }
  std::vector<std::shared_ptr<KeyFrame>> CovisiblesByWeight(int min_weight) const;
  int Weight(uint64_t other_id) const;
  const std::map<uint64_t, int>& connection_weights() const { return weights_; }

  // Spanning tree.
  std::shared_ptr<KeyFrame> parent() const { return parent_.lock(); }
  std::vector<std::shared_ptr<KeyFrame>> children() const;

  bool bad() const { return bad_; }

  // Scratch of the tracker and local mapping.
  size_t track_reference_for_frame = static_cast<size_t>(-1);
  size_t reloc_query_frame = static_cast<size_t>(-1);
  uint64_t ba_local_for_kf = static_cast<uint64_t>(-1);
  uint64_t ba_fixed_for_kf = static_cast<uint64_t>(-1);
  uint64_t fuse_target_for_kf = static_cast<uint64_t>(-1);

 private:
  friend class Map;
  friend struct MapCodec;
  uint64_t id_;
  size_t frame_index_;
  double timestamp_;
  std::shared_ptr<const Features> features_;
  geometry::SE3 T_cam_world_, T_world_cam_;
  std::vector<std::shared_ptr<MapPoint>> map_points_;
  std::map<uint64_t, int> weights_;
  std::vector<std::pair<int, std::weak_ptr<KeyFrame>>> ordered_;  // by weight, descending
  std::weak_ptr<KeyFrame> parent_;
  std::map<uint64_t, std::weak_ptr<KeyFrame>> children_;
  bool first_connection_ = true;
  bool bad_ = false;
};

// What is left of a culled keyframe: enough to re-express frames that referred to it.
struct ErasedKeyFrame {
  uint64_t parent_id;
  geometry::SE3 T_cam_parent;  // this keyframe's camera from its parent's camera
};

class Map {
 public:
  Map() = default;
  Map(const Map&) = delete;
  Map& operator=(const Map&) = delete;

  std::mutex& mutex() const { return mutex_; }

  uint64_t NewKeyFrameId() { return next_kf_id_++; }
  uint64_t NewMapPointId() { return next_mp_id_++; }

  void AddKeyFrame(const std::shared_ptr<KeyFrame>& kf);
  void AddMapPoint(const std::shared_ptr<MapPoint>& mp);
  std::shared_ptr<KeyFrame> GetKeyFrame(uint64_t id) const;
  std::vector<std::shared_ptr<KeyFrame>> KeyFrames() const;  // sorted by id
  std::vector<std::shared_ptr<MapPoint>> MapPoints() const;  // sorted by id
  size_t NumKeyFrames() const { return keyframes_.size(); }
  size_t NumMapPoints() const { return map_points_.size(); }
  std::optional<uint64_t> InitialKeyFrameId() const { return initial_kf_id_; }
  const std::unordered_map<uint64_t, ErasedKeyFrame>& erased_keyframes() const {
    return erased_keyframes_;
  }
  void Clear();

  // Observation bookkeeping (keeps both sides consistent).
  void AddObservation(const std::shared_ptr<MapPoint>& mp, const std::shared_ptr<KeyFrame>& kf,
                      int idx);
  // Removes kf's observation of mp; a point left with <= 2 observations becomes bad.
  void EraseObservation(const std::shared_ptr<MapPoint>& mp, uint64_t kf_id);
  void SetBad(const std::shared_ptr<MapPoint>& mp);
  // Merges mp into `by` (fusion of duplicates).
  void Replace(const std::shared_ptr<MapPoint>& mp, const std::shared_ptr<MapPoint>& by);
  // Mean viewing direction, distance range and the representative descriptor.
  void UpdateNormalAndDepth(MapPoint& mp) const;
  void ComputeDistinctiveDescriptor(MapPoint& mp) const;

  // Rebuilds kf's covisibility edges from shared points, and its spanning-tree parent.
  void UpdateConnections(const std::shared_ptr<KeyFrame>& kf);
  // Culls a keyframe: removes its observations and edges, re-parents its children.
  void SetBad(const std::shared_ptr<KeyFrame>& kf);

  // T_world_cam for a frame tracked relative to keyframe ref_id (T_cam_ref), following the spanning
  // tree past culled keyframes.
  std::optional<geometry::SE3> ResolveRelativePose(uint64_t ref_id,
                                                   const geometry::SE3& T_cam_ref) const;

 private:
  friend struct MapCodec;
  void AddConnection(KeyFrame& kf, const std::shared_ptr<KeyFrame>& other, int weight);
  void EraseConnection(KeyFrame& kf, uint64_t other_id);
  void SortConnections(KeyFrame& kf);

  mutable std::mutex mutex_;
  std::map<uint64_t, std::shared_ptr<KeyFrame>> keyframes_;
  std::map<uint64_t, std::shared_ptr<MapPoint>> map_points_;
  std::unordered_map<uint64_t, ErasedKeyFrame> erased_keyframes_;
  std::optional<uint64_t> initial_kf_id_;
  uint64_t next_kf_id_ = 0, next_mp_id_ = 0;
};

}  // namespace hsdslam::sparse
