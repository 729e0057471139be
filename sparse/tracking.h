// RGB-D tracking (ORB-SLAM3 V1.0 Tracking, non-inertial): initialisation, constant-velocity motion
// model, reference-keyframe tracking with BoW, local-map tracking, the keyframe decision and
// relocalisation. One call of Track() per frame, from one thread.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "geometry/se3.h"
#include "sparse/frame.h"
#include "sparse/keyframe_database.h"
#include "sparse/local_mapping.h"
#include "sparse/map.h"
#include "sparse/vocabulary.h"

namespace hsdslam::sparse {

enum class TrackingState { kNotInitialized, kOk, kRecentlyLost, kLost };
std::string TrackingStateName(TrackingState s);
// How a frame's pose was found (kNone: it was not).
enum class TrackingMethod { kNone, kInit, kMotionModel, kReferenceKeyFrame, kRelocalisation };
std::string TrackingMethodName(TrackingMethod m);

struct TrackingOptions {
  double fps = 30.0;                  // mMaxFrames (keyframe and relocalisation windows)
  int init_min_keypoints = 500;       // ORB-SLAM: a frame with more than 500 keypoints
  int init_min_depth_points = 100;    // ours: also require this many keypoints with depth
  double lost_timeout_s = 3.0;        // RECENTLY_LOST -> LOST
  int bow_levels_up = 3;              // direct-index level for BoW matching
  double motion_model_radius = 15.0;  // RGB-D search radius (x scale of the octave)
  double local_map_radius = 3.0;
  int max_local_keyframes = 80;
  void Check() const;
};

struct StageTimes {
  double track_ms = 0, local_map_ms = 0, keyframe_ms = 0;
};

struct TrackResult {
  TrackingState state = TrackingState::kNotInitialized;
  std::optional<geometry::SE3> T_world_cam;  // as tracked (before later refinement)
  int inliers = 0;
  TrackingMethod method = TrackingMethod::kNone;
  std::shared_ptr<KeyFrame> new_keyframe;  // to be handed to local mapping by the caller
  StageTimes times;
};

class Tracking {
 public:
  Tracking(const TrackingOptions& options, std::shared_ptr<const Vocabulary> vocabulary, Map& map,
           KeyFrameDatabase& database, LocalMapping& local_mapping);

  // Tracks one frame. Takes the map mutex itself; the caller passes
  // result.new_keyframe to LocalMapping::InsertKeyFrame after this returns.
  TrackResult Track(std::shared_ptr<Features> features, size_t index, double timestamp);

  TrackingState state() const { return state_; }

  // Where each tracked frame sits relative to its reference keyframe (for the final trajectory,
  // re-expressed after BA).
  struct Record {
    size_t index;
    double timestamp;
    uint64_t reference_kf_id;
    geometry::SE3 T_cam_ref;
    bool lost;  // the frame was not tracked: the previous frame's relative pose
                // is repeated
  };
  const std::vector<Record>& records() const { return records_; }

 private:
  bool Initialize();
  bool TrackReferenceKeyFrame();
  bool TrackWithMotionModel();
  bool TrackLocalMap();
  bool Relocalize();
  void UpdateLocalKeyFrames();
  void UpdateLocalPoints();
  void SearchLocalPoints();
  bool NeedNewKeyFrame() const;
  std::shared_ptr<KeyFrame> CreateNewKeyFrame();
  std::shared_ptr<MapPoint> CreatePoint(const std::shared_ptr<KeyFrame>& kf, size_t i);
  int DiscardOutliers();

  TrackingOptions options_;
  std::shared_ptr<const Vocabulary> vocabulary_;
  Map& map_;
  KeyFrameDatabase& database_;
  LocalMapping& local_mapping_;

  TrackingState state_ = TrackingState::kNotInitialized;
  Frame current_, last_;
  bool has_last_ = false;
  std::optional<geometry::SE3> velocity_;  // T_cur_last
  std::shared_ptr<KeyFrame> reference_kf_;
  std::shared_ptr<KeyFrame> last_keyframe_;
  size_t last_keyframe_frame_ = 0;
  std::optional<size_t> last_reloc_frame_;
  double time_lost_ = 0.0;
  int inliers_ = 0;
  std::vector<std::shared_ptr<KeyFrame>> local_keyframes_;
  std::vector<std::shared_ptr<MapPoint>> local_points_;
  std::vector<Record> records_;
};

}  // namespace hsdslam::sparse
