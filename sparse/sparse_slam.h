// The sparse SLAM system: ORB extraction, tracking and local mapping over one map. It knows nothing
// of the dense map; loop closing works on the keyframes local mapping has finished.
#pragma once

#include <filesystem>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "sparse/keyframe_database.h"
#include "sparse/local_mapping.h"
#include "sparse/loop_closing.h"
#include "sparse/map.h"
#include "sparse/orb_extractor.h"
#include "sparse/tracking.h"
#include "sparse/vocabulary.h"

namespace hsdslam::sparse {

struct SparseSlamOptions {
  OrbExtractorOptions orb;
  TrackingOptions tracking;
  LocalMappingOptions mapping;
  LoopClosingOptions loops;  // loops.deterministic follows `deterministic` (false alone: error)
  // Deterministic mode: a loop's global BA is merged at the first frame this many frames after the
  // loop keyframe's (waiting for it there if needed), so the result does not depend on timing.
  // 100: its 30 iterations (about 5 s on the default loop) then run on the core that local BA
  // leaves idle, instead of stalling tracking at the merge (20 frames: 1.3 s slowest frame, 100:
  // 0.23 s; the same accuracy over ten loop renders; docs/BENCHMARKS.md, "Global BA").
  size_t global_ba_merge_frames = 100;
  // Deterministic mode: a keyframe's local BA is written back (with keyframe culling and the
  // hand-over to the loop closer) before the frame this many frames after the keyframe's is
  // tracked; the frames between are tracked against the map as local mapping edited it, while the
  // BA solves on a copy in the mapping thread. 1 waits for the whole of local mapping at the next
  // frame. A keyframe wanted while a BA is pending waits for it. Used only when local mapping has
  // its thread in deterministic mode (it then sets mapping.staged). 1 by default: tracking frames
  // against the map before its BA costs accuracy where keyframes come often (7-Scenes 0-599: ATE
  // 0.0347 m at 1, 0.036-0.039 m at 2-10), while a lag of 10 hides a BA behind the frames that
  // follow (rendered pan: slowest frame 4x the median instead of 20x); docs/BENCHMARKS.md.
  size_t ba_lag_frames = 1;
  // Deterministic mode at lag 1: the loop closer detects on a keyframe while its local BA solves
  // (nothing writes the map then), and corrects after the BA is written back. Detection then
  // reads the keyframe's pose before its BA. false detects after the write-back.
  bool loop_detection_beside_ba = true;
  double th_depth = 40.0;  // ORB-SLAM ThDepth: close points have depth < ThDepth * b
  // For cameras without a baseline (RGB-D): the virtual bf = b * fx in pixel-metres, 40 as in
  // ORB-SLAM's TUM configs (b = 0.0773 m at TUM's fx).
  double virtual_bf = 40.0;
  // A keypoint whose depth neighbourhood is not locally planar (relative second difference of
  // inverse depth above this; jumps and holes) gets no depth and is treated as monocular: corners
  // on silhouettes read the background's depth half of the time. 0 keeps every depth (ORB-SLAM,
  // the library's default); the commands take 0.03 for network-like depth, whose silhouettes are
  // blurred (pipeline::DefaultDepthEdge, where the measurement is).
  double depth_edge_threshold = 0.0;
  // How far the depth maps are trusted, relative to ORB-SLAM's virtual stereo model. A depth d
  // becomes the right-image coordinate uR = u - w * b * fx / d, whitened by the keypoint's pixel
  // sigma, so its information grows with w^2 (depth sigma = d^2 * sigma_px / (w * b * fx)); the
  // uR gates of matching and triangulation tighten likewise. th_depth and the baseline tests do
  // not change. Depth exact up to rendering (ground truth) wants w ~ 10: with w = 1, local BA lets
  // the weak depth terms give way and rendered drives come out ~1 % too long (docs/BENCHMARKS.md);
  // noisy depth (Kinect, networks) is best at 1.
  double depth_weight = 1.0;
  // The same input gives the same output: local mapping still runs in its own thread, overlapping
  // the next frame's feature extraction (and whatever the caller does between frames, e.g. depth
  // inference), but tracking waits until it is idle before touching the map. false is ORB-SLAM's
  // free-running mode: tracking and mapping race, a little faster, not reproducible.
  bool deterministic = true;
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
  TrackingMethod method = TrackingMethod::kNone;
  std::vector<std::string> warnings;  // bad input noticed on this frame
  // Per-stage wall time in milliseconds (mapping: time spent waiting for the back end before
  // tracking, deterministic mode only, or the whole local mapping when it is synchronous).
  double extract_ms = 0, track_ms = 0, local_map_ms = 0, keyframe_ms = 0, mapping_ms = 0,
         total_ms = 0;
};

// A frame's work that reads nothing of the map (input checks, ORB features): SparseSlam::Prepare.
struct PreparedFrame {
  std::shared_ptr<Features> features;
  size_t index = 0;
  double timestamp = 0;
  std::vector<std::string> warnings;
  double extract_ms = 0;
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
  // The same in two steps. Prepare reads no map state, so a caller may run it for the next frame
  // on another thread while ProcessFrame runs (one Prepare at a time); the result is the same.
  // Prepare throws std::invalid_argument for an image that is empty, not CV_8UC1 or of the wrong
  // size.
  PreparedFrame Prepare(const cv::Mat& gray, const cv::Mat& depth, size_t index,
                        double timestamp) const;
  FrameResult ProcessFrame(PreparedFrame frame);
  // Waits until local mapping has processed every keyframe.
  void Finish();

  // The map on disk (sparse/map_io.h). SaveMap after Finish(); LoadMap before the first frame,
  // into this (empty) system: tracking then relocalises into the loaded map and reports poses in
  // its frame; with `localize` no keyframes are added. Both throw io::IoError naming the file.
  void SaveMap(const std::filesystem::path& file) const;
  void LoadMap(const std::filesystem::path& file, bool localize);

  // Current keyframe poses (they change after local BA), sorted by id.
  std::vector<KeyFramePose> KeyFramePoses() const;
  // One entry per frame tracked so far (frames before initialisation have none), each re-expressed
  // through its reference keyframe's current pose.
  std::vector<TrajectoryEntry> Trajectory() const;
  std::vector<Eigen::Vector3d> MapPointPositions() const;
  size_t NumKeyFrames() const;
  size_t NumMapPoints() const;
  LocalMappingStats MappingStats() const { return local_mapping_->Stats(); }
  // Receives each accepted loop (from the loop-closing or global-BA thread).
  void SetLoopObserver(LoopClosing::Observer observer);
  std::vector<LoopRecord> Loops() const { return loop_closing_->Loops(); }
  LoopClosingStats LoopStats() const { return loop_closing_->Stats(); }

  const OrbExtractor& extractor() const { return *extractor_; }
  const Calibration& calibration() const { return *calib_; }
  Map& map() { return *map_; }

 private:
  // Deterministic mode: blocks until the back end (local mapping) is idle.
  // Also waits for the loop closer, and merges a pending global BA once `index` is far enough
  // past its loop.
  void WaitForBackEnd(size_t index);
  // Waits until local mapping (BA written back) and the loop closer are idle.
  void CompleteBackEnd();

  SparseSlamOptions options_;
  std::unique_ptr<OrbExtractor> extractor_;
  std::shared_ptr<const Calibration> calib_;
  std::shared_ptr<const Vocabulary> vocabulary_;
  std::unique_ptr<Map> map_;
  std::unique_ptr<KeyFrameDatabase> database_;
  std::unique_ptr<LocalMapping> local_mapping_;  // after map_: its thread stops first
  std::unique_ptr<LoopClosing> loop_closing_;
  std::unique_ptr<Tracking> tracking_;
  std::optional<double> last_timestamp_;
  std::optional<size_t> pending_ba_frame_;  // frame of the keyframe whose BA is not written back
};

}  // namespace hsdslam::sparse
