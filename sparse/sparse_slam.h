// The sparse SLAM system: ORB extraction, tracking and local mapping over one map. It knows nothing
// of the dense map; a loop closer can subscribe to processed keyframes.
#pragma once

#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "sparse/keyframe_database.h"
#include "sparse/local_mapping.h"
#include "sparse/map.h"
#include "sparse/orb_extractor.h"
#include "sparse/tracking.h"
#include "sparse/vocabulary.h"

namespace hsdslam::sparse {

struct SparseSlamOptions {
  OrbExtractorOptions orb;
  TrackingOptions tracking;
  LocalMappingOptions mapping;
  double th_depth = 40.0;  // ORB-SLAM ThDepth: close points have depth < ThDepth * b
  // For cameras without a baseline (RGB-D): the virtual bf = b * fx in pixel-metres, 40 as in
  // ORB-SLAM's TUM configs (b = 0.0773 m at TUM's fx).
  double virtual_bf = 40.0;
  // Runs local mapping synchronously after each keyframe instead of in its own thread: the same
  // input then gives the same output, at the cost of tracking waiting for mapping.
  bool deterministic = false;
  void Check() const;
};

struct FrameResult {
  size_t index = 0;
  double timestamp = 0;
  TrackingState state = TrackingState::kNotInitialized;
  std::optional<geometry::SE3> T_world_cam;  // as tracked, before later refinement
  int inliers = 0;
  int num_features = 0;
  bool keyframe = false;
  std::string method;
  std::vector<std::string> warnings;  // bad input noticed on this frame
  // Per-stage wall time in milliseconds (mapping: synchronous local mapping only).
  double extract_ms = 0, track_ms = 0, local_map_ms = 0, keyframe_ms = 0, mapping_ms = 0,
         total_ms = 0;
};

struct KeyFramePose {
  uint64_t id = 0;
  size_t frame_index = 0;
  double timestamp = 0;
  geometry::SE3 T_world_cam;
};

struct TrajectoryEntry {
  size_t index = 0;
  double timestamp = 0;
  geometry::SE3 T_world_cam;
  bool tracked = true;  // false: the frame was lost and repeats the last relative pose
};

class SparseSlam {
 public:
  // baseline <= 0 selects options.virtual_bf / fx. The vocabulary must not be empty.
  SparseSlam(const geometry::PinholeCamera& camera, double baseline,
             std::shared_ptr<const Vocabulary> vocabulary, const SparseSlamOptions& options);
  ~SparseSlam();
  SparseSlam(const SparseSlam&) = delete;
  SparseSlam& operator=(const SparseSlam&) = delete;

  // gray: CV_8UC1; depth: CV_32FC1 metres aligned with gray, 0 = invalid, may be empty.
  FrameResult ProcessFrame(const cv::Mat& gray, const cv::Mat& depth, size_t index,
                           double timestamp);
  // Waits until local mapping has processed every keyframe.
  void Finish();

  // Current keyframe poses (they change after local BA), sorted by id.
  std::vector<KeyFramePose> KeyFramePoses() const;
  // One entry per frame tracked so far (frames before initialisation have none), each re-expressed
  // through its reference keyframe's current pose.
  std::vector<TrajectoryEntry> Trajectory() const;
  std::vector<Eigen::Vector3d> MapPointPositions() const;
  size_t NumKeyFrames() const;
  size_t NumMapPoints() const;
  LocalMappingStats MappingStats() const { return local_mapping_->Stats(); }
  void SetKeyFrameObserver(LocalMapping::KeyFrameObserver observer);

  const OrbExtractor& extractor() const { return *extractor_; }
  const Calibration& calibration() const { return *calib_; }
  Map& map() { return *map_; }

 private:
  SparseSlamOptions options_;
  std::unique_ptr<OrbExtractor> extractor_;
  std::shared_ptr<const Calibration> calib_;
  std::shared_ptr<const Vocabulary> vocabulary_;
  std::unique_ptr<Map> map_;
  std::unique_ptr<KeyFrameDatabase> database_;
  std::unique_ptr<LocalMapping> local_mapping_;  // after map_: its thread stops first
  std::unique_ptr<Tracking> tracking_;
  std::optional<double> last_timestamp_;
};

}  // namespace hsdslam::sparse
