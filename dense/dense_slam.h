// The dense-only SLAM loop (ElasticFusion mode without loop closure): predict, track frame to
// model, fuse only frames whose tracking succeeded. Knows nothing of the sparse tracker: it takes
// RGB-D frames and an optional initial pose and returns the refined pose.
#pragma once

#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>

#include "dense/deformation_graph.h"
#include "dense/frame_to_model_tracker.h"
#include "dense/fusion.h"
#include "dense/local_loop.h"
#include "dense/prediction.h"
#include "dense/surfel_map.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::dense {

struct DenseSlamOptions {
  SurfelMapOptions map;
  PreprocessOptions preprocess;
  FusionOptions fusion;
  TrackerOptions tracker;
  // Depth range of the model prediction (EF's maxDepthProcessed is 20 m indoors).
  float prediction_max_depth = 80.0f;
  // Track against stable surfels only (EF) while they cover at least this fraction of the image;
  // below it (the start, newly seen areas) all active surfels are used (0 = always all).
  float stable_tracking_coverage = 0.5f;
  // Initial pose of tracking when the caller gives none: the last tracked pose times the last
  // inter-frame motion (constant velocity). ElasticFusion starts from the previous pose, which
  // only works while the motion between frames is inside the ICP gates (hand-held, 30 Hz); a car
  // moves about 1.3 m per KITTI frame. Off = track from the previous pose.
  bool constant_velocity_prior = true;
  // When tracking from the prior fails, try again from the previous pose (zero motion).
  bool retry_from_previous_pose = true;
  // While no motion is known (the second frame, or once the prior was dropped) and tracking
  // from the previous pose fails, try these translations along the camera's optical axis
  // (+-k * step, k = 1..steps) and keep the hypothesis that tracks with the most ICP inliers.
  // 0 = off.
  float bootstrap_forward_step_m = 0.5f;
  int bootstrap_forward_steps = 6;
  // The motion prior is dropped after this many consecutive failed frames (it is stale).
  int max_frames_extrapolated = 5;
  // A depth image bit-identical to the previous one is a repeated sensor frame (59 of the 600
  // 7-Scenes frames, while the camera moves): tracking it would pull the pose back to the last one.
  // Such a frame gets the predicted pose and is neither tracked nor fused.
  bool skip_repeated_depth = true;
  // When the caller gives a pose and tracking from it fails, fuse the frame at the caller's pose
  // instead of dropping it (the hybrid pipeline: the sparse tracker's pose is trusted).
  bool fuse_at_caller_pose = false;
  // A caller's pose is replaced by the aligned one only when the alignment does not raise the
  // joint cost of the caller's pose (TrackerOptions::require_lower_cost; the hybrid system).
  bool refine_only_if_lower_cost = false;
  // A caller's pose is refined only along the directions the model pins down and kept along the
  // others (TrackerOptions::degenerate_directions = kKeepInitial for the caller's pose), instead
  // of failing the frame as poorly constrained.
  bool keep_caller_pose_where_degenerate = false;
  // ElasticFusion's local loop closure (dense/local_loop.h), tried after tracking, before fusion.
  LocalLoopOptions local_loop;
  void Check() const;
};

// The stable-confidence threshold for a depth source's noise model. Structured light and LiDAR:
// ElasticFusion's 10. Relative (network), stereo and exact depth: 3 (see dense_slam.cc for the
// measurements behind it).
float DefaultStableConfidence(const io::DepthNoiseModel& noise);
// DenseSlamOptions::stable_tracking_coverage for a source: 0 (always all active surfels) for
// exact depth, 0.5 (EF's stable-only model once it covers half the image) otherwise.
float DefaultStableTrackingCoverage(const io::DepthNoiseModel& noise);
// The depth cut-off (fusion, tracking, model prediction) for a depth source's noise model: 40 m
// for relative (network) noise, 80 m otherwise (the measurement is in dense_slam.cc).
float DefaultMaxDepth(const io::DepthNoiseModel& noise);
// TrackerOptions::early_refusal_cov_factor for a source: 2 for relative (network) noise, 0 (off)
// otherwise (the measurement is in dense_slam.cc).
double DefaultEarlyRefusalCovFactor(const io::DepthNoiseModel& noise);
// TrackerOptions::early_refusal_jump_factor for a source: the same split (2 / off).
double DefaultEarlyRefusalJumpFactor(const io::DepthNoiseModel& noise);

// Sets the noise model of fusion and tracking and the stable threshold for a depth source.
void ApplyDepthNoise(const io::DepthNoiseModel& noise, DenseSlamOptions* options);
// A configuration's placeholders: noise models marked from-source, c_stable 0, the depth
// cut-offs 0, stable_tracking_coverage -1 and the tracker's early refusal factors -1 mean "what
// the depth source states"; Resolve fills
// only those, so values a user set are kept.
void MarkDepthNoiseFromSource(DenseSlamOptions* options);
void ResolveDepthNoise(const io::DepthNoiseModel& noise, DenseSlamOptions* options);

// Which initial pose tracking converged from: the caller's, the constant-velocity prediction,
// the previous pose, a forward/backward hypothesis (bootstrap); kNone: first frame or failed.
enum class TrackingInit { kNone, kCaller, kVelocity, kPrevious, kBootstrap };
std::string TrackingInitName(TrackingInit init);

struct DenseFrameResult {
  int frame = 0;  // running frame number (the surfels' time)
  geometry::SE3 T_world_cam;
  bool tracked = false;  // tracking succeeded (always true for the first frame)
  bool fused = false;
  std::string failure;
  TrackingInit init = TrackingInit::kNone;
  bool repeated_depth = false;  // skipped: the same depth as the previous frame
  TrackingResult tracking;
  FusionStats fusion;
  double ms_preprocess = 0, ms_tracking = 0, ms_fusion = 0, ms_prediction = 0;
  size_t surfels = 0;
  size_t surfels_in_view = 0;  // visited by the tracking prediction
  LocalLoopResult local_loop;
  // The graph of a local loop that bent the map (kDeformed), for the caller's own poses.
  std::shared_ptr<const DeformationGraph> local_loop_graph;
};

class DenseSlam {
 public:
  DenseSlam(const geometry::PinholeCamera& camera, DenseSlamOptions options = {});

  // `image` CV_8UC3 BGR or CV_8UC1; `depth` CV_32F metres (0 invalid). Without an initial pose
  // tracking starts from the constant-velocity prediction (see the options for the fall-backs).
  // The first frame is placed at the initial pose (identity by default) and defines the map.
  // With `track` false and a pose given, the frame is fused at that pose without tracking (the
  // hybrid system's mode O).
  DenseFrameResult Process(const cv::Mat& image, const cv::Mat& depth,
                           const std::optional<geometry::SE3>& T_world_init = std::nullopt,
                           bool track = true, bool try_local_loop = true);

  // Bends the map (every surfel by its init time) and the last tracked pose with an optimised
  // deformation graph, then re-renders the tracking model (a loop closure).
  void Deform(const DeformationGraph& graph);

  // Continues from a saved map (dense/surfel_map_io.h), before the first frame: the surfels'
  // clock resumes at `now`. Frames wait (neither tracked nor fused) until a caller's pose places
  // the camera in the map; the surfels then in view are reactivated, as after an ElasticFusion
  // loop, so that fusion merges into them instead of doubling them. With `localize` frames are
  // tracked against the whole map (active or not) and never fused: the map stays as loaded.
  void ContinueFrom(SurfelMap map, int now, bool localize);
  // A loaded map still waiting for the caller's first pose.
  bool awaiting_placement() const { return awaiting_placement_; }
  bool localizing() const { return localize_; }

  const SurfelMap& map() const { return map_; }
  // Frame number of the last tracked (or caller-placed) frame, -1 before the first.
  int last_tracked_frame() const { return last_tracked_frame_; }
  const geometry::PinholeCamera& camera() const { return camera_; }
  const DenseSlamOptions& options() const { return options_; }
  int frames() const { return frame_; }

 private:
  // Renders the tracking model at T_world_cam into last_prediction_.
  PredictionOptions Prediction(TimeFilter mode) const;
  void PredictForTracking(const geometry::SE3& T_world_cam);
  // The caller's first pose in a loaded map: reactivate what it sees (unless localizing) and
  // render the tracking model there.
  void PlaceInLoadedMap(const geometry::SE3& T_world_cam);
  // Registers the active model against the inactive one at res->T_world_cam; an accepted loop
  // bends the map (and moves res->T_world_cam) or reactivates the old surfels.
  void TryLocalLoop(DenseFrameResult* res);
  // Fuses a tracked (or caller-placed) frame and renders the tracking model at its pose.
  void FuseAndPredict(const InputFrame& input, DenseFrameResult* res);
  bool UseVelocity() const;
  // The caller's pose, else the constant-velocity prediction (or the last pose without one).
  geometry::SE3 PredictedPose(const std::optional<geometry::SE3>& T_world_init) const;
  // Tracks from the caller's pose, or from the motion prior with the fall-backs of the options.
  TrackingResult TrackWithFallbacks(const InputFrame& input,
                                    const std::optional<geometry::SE3>& T_world_init,
                                    TrackingInit* init) const;

  geometry::PinholeCamera camera_;
  DenseSlamOptions options_;
  FrameToModelTracker tracker_;
  FrameToModelTracker refiner_;         // for a caller's pose (see refine_only_if_lower_cost)
  FrameToModelTracker loop_registrar_;  // active to inactive model (local loops)
  SurfelMap map_;
  int frame_ = 0;
  int fused_frames_ = 0;
  geometry::SE3 T_world_last_;  // pose of the last successfully tracked frame
  int last_tracked_frame_ = -1;
  bool awaiting_placement_ = false;  // ContinueFrom: no caller pose yet
  bool localize_ = false;            // ContinueFrom(localize): track, never fuse
  // Motion of one frame, T_last_next in the last camera's frame, while known.
  std::optional<geometry::SE3> velocity_;
  cv::Mat last_depth_;               // the previous input depth, to spot repeated frames
  ModelPrediction last_prediction_;  // rendered at T_world_last_ after its fusion
  // Splat buffers reused from frame to frame (fresh ones cost page faults on every frame).
  Predictor predictor_;
  ModelPrediction index_map_;            // all active surfels at the tracked pose, for fusion
  bool index_map_current_ = false;       // index_map_ already rendered at this frame's pose
  ModelPrediction inactive_prediction_;  // local loops: the old surface in view
};

}  // namespace hsdslam::dense
