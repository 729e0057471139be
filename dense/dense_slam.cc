#include "dense/dense_slam.h"

#include <chrono>
#include <cstring>
#include <stdexcept>

namespace hsdslam::dense {
namespace {

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Bitwise equality (NaN-safe, unlike a norm of the difference).
bool SameBits(const cv::Mat& a, const cv::Mat& b) {
  if (a.empty() || a.size() != b.size() || a.type() != b.type()) return false;
  const size_t row_bytes = a.cols * a.elemSize();
  for (int y = 0; y < a.rows; ++y) {
    if (std::memcmp(a.ptr(y), b.ptr(y), row_bytes) != 0) return false;
  }
  return true;
}

// Stable threshold for network-like (relative) and stereo noise: measured on the loop render
// (300 frames, docs/BENCHMARKS.md): 2 / 3 / 5 give completeness 48 / 43 / 37 % within 0.25 m and
// accuracy 0.211 / 0.201 / 0.195 m. Exact depth takes 3 as well, and tracks against all active
// surfels (coverage 0): its unconfirmed surfels are as good as its confirmed ones, and a car sees
// a surface a few times before it leaves the 20-frame window, so EF's 10 removed most of the map
// (loop render, two seeds: completeness within 0.1 m 25.7 -> 48 %, docs/BENCHMARKS.md).
// Tracking against the stable surfels alone at 3 failed the covariance gate at 320x96.
constexpr float kStableConfidenceNetwork = 3.0f;
constexpr float kStableConfidenceExact = 3.0f;
constexpr float kStableTrackingCoverageExact = 0.0f;
constexpr float kStableTrackingCoverageOther = 0.5f;

// Depth cut-off for relative (network) noise: the paper's KITTI setting (--d 40). Measured on the
// loop render with `predicted` and the town network (docs/BENCHMARKS.md, 2026-12-21): beyond
// 40 m a 5-10 % depth error is 2-4 m, and cutting there takes the map's points beyond 1 m of the
// surface 7.7 -> 4.2 %, 11.0 -> 8.5 % (two seeds) and 23.1 -> 14.3 % (network). Other sources:
// 80 m, about where rendered and KITTI scenes end.
constexpr float kMaxDepthNetwork = 40.0f;
constexpr float kMaxDepthOther = 80.0f;

// The tracker's early refusal (TrackerOptions::early_refusal_cov_factor) for relative noise.
// Measured on the loop render (docs/BENCHMARKS.md, 2026-12-22): after the coarse levels the
// full-resolution covariance over the final one was 0.57-1.60 (1st-99th percentile, 300 frames of
// the town network) and 0.13-1.20 (`predicted`); at 2 the check refused 88 % of the network's
// frames before the full-resolution steps, none that passed without it, and the 927-frame runs
// of both wrote the same trajectory and map as without it. Exact and sensor depth keep it off:
// their frames pass (0 of 300 refused on either), so it would only cost an evaluation, and on
// exact depth one frame in 927 was 45x above its final covariance (the coarse levels had left
// it with 55 % instead of 77 % inliers) and was refused wrongly.
constexpr double kEarlyRefusalCovFactorNetwork = 2.0;
// And for the jump gates (TrackerOptions::early_refusal_jump_factor), measured on the whole default
// loop with `predicted` (2026-12-22): of the 201 frames the coarse levels had moved more than
// 0.6 m (twice the 0.3 m gate) from the sparse pose, 143 failed the jump gate at the end and 58
// the covariance gate, none passed; at 1.5x one of 346 would have passed.
constexpr double kEarlyRefusalJumpFactorNetwork = 2.0;

TrackerOptions RefinerOptions(const DenseSlamOptions& o) {
  TrackerOptions t = o.tracker;
  t.require_lower_cost = t.require_lower_cost || o.refine_only_if_lower_cost;
  if (o.keep_caller_pose_where_degenerate) {
    t.degenerate_directions = DegenerateDirections::kKeepInitial;
  }
  return t;
}

}  // namespace

float DefaultStableConfidence(const io::DepthNoiseModel& noise) {
  switch (noise.kind) {
    case io::DepthNoiseKind::kRelative:
    case io::DepthNoiseKind::kStereo:
      return kStableConfidenceNetwork;
    case io::DepthNoiseKind::kExact:
      return kStableConfidenceExact;
    case io::DepthNoiseKind::kConstant:
    case io::DepthNoiseKind::kStructuredLight:
    case io::DepthNoiseKind::kFromSource:
      break;
  }
  return 10.0f;
}

float DefaultStableTrackingCoverage(const io::DepthNoiseModel& noise) {
  return noise.kind == io::DepthNoiseKind::kExact ? kStableTrackingCoverageExact
                                                  : kStableTrackingCoverageOther;
}

float DefaultMaxDepth(const io::DepthNoiseModel& noise) {
  return noise.kind == io::DepthNoiseKind::kRelative ? kMaxDepthNetwork : kMaxDepthOther;
}

double DefaultEarlyRefusalCovFactor(const io::DepthNoiseModel& noise) {
  return noise.kind == io::DepthNoiseKind::kRelative ? kEarlyRefusalCovFactorNetwork : 0.0;
}

double DefaultEarlyRefusalJumpFactor(const io::DepthNoiseModel& noise) {
  return noise.kind == io::DepthNoiseKind::kRelative ? kEarlyRefusalJumpFactorNetwork : 0.0;
}

std::string TrackingInitName(TrackingInit init) {
  switch (init) {
    case TrackingInit::kNone:
      return "none";
    case TrackingInit::kCaller:
      return "caller";
    case TrackingInit::kVelocity:
      return "velocity";
    case TrackingInit::kPrevious:
      return "previous";
    case TrackingInit::kBootstrap:
      return "bootstrap";
  }
  return "?";
}

void ApplyDepthNoise(const io::DepthNoiseModel& noise, DenseSlamOptions* options) {
  noise.Check();
  options->fusion.noise = noise;
  options->tracker.noise = noise;
  options->map.c_stable = DefaultStableConfidence(noise);
  options->stable_tracking_coverage = DefaultStableTrackingCoverage(noise);
  options->tracker.early_refusal_cov_factor = DefaultEarlyRefusalCovFactor(noise);
  options->tracker.early_refusal_jump_factor = DefaultEarlyRefusalJumpFactor(noise);
}

void ResolveDepthNoise(const io::DepthNoiseModel& noise, DenseSlamOptions* options) {
  noise.Check();
  if (options->fusion.noise.IsFromSource()) options->fusion.noise = noise;
  if (options->tracker.noise.IsFromSource()) options->tracker.noise = noise;
  if (options->map.c_stable == 0.0f) options->map.c_stable = DefaultStableConfidence(noise);
  if (options->preprocess.max_depth == 0.0f) options->preprocess.max_depth = DefaultMaxDepth(noise);
  if (options->prediction_max_depth == 0.0f) {
    options->prediction_max_depth = DefaultMaxDepth(noise);
  }
  if (options->stable_tracking_coverage < 0.0f) {
    options->stable_tracking_coverage = DefaultStableTrackingCoverage(noise);
  }
  if (options->tracker.early_refusal_cov_factor < 0.0) {
    options->tracker.early_refusal_cov_factor = DefaultEarlyRefusalCovFactor(noise);
  }
  if (options->tracker.early_refusal_jump_factor < 0.0) {
    options->tracker.early_refusal_jump_factor = DefaultEarlyRefusalJumpFactor(noise);
  }
}

void MarkDepthNoiseFromSource(DenseSlamOptions* options) {
  options->fusion.noise = options->tracker.noise = io::DepthNoiseModel::FromSource();
  options->map.c_stable = 0.0f;
  options->preprocess.max_depth = options->prediction_max_depth = 0.0f;
  options->stable_tracking_coverage = -1.0f;
  options->tracker.early_refusal_cov_factor = options->tracker.early_refusal_jump_factor = -1.0;
}

void DenseSlamOptions::Check() const {
  local_loop.Check();
  map.Check();
  preprocess.Check();
  fusion.Check();
  tracker.Check();
  if (!(prediction_max_depth > preprocess.min_depth)) {
    throw std::invalid_argument("DenseSlamOptions: prediction_max_depth must exceed min_depth");
  }
  if (!(stable_tracking_coverage >= 0.0f && stable_tracking_coverage <= 1.0f)) {
    throw std::invalid_argument("DenseSlamOptions: stable_tracking_coverage must be in [0, 1]");
  }
  if (!(bootstrap_forward_step_m > 0.0f) || bootstrap_forward_steps < 0 ||
      bootstrap_forward_steps > 50) {
    throw std::invalid_argument(
        "DenseSlamOptions: bootstrap_forward_step_m > 0 and bootstrap_forward_steps in 0..50");
  }
  if (max_frames_extrapolated < 0) {
    throw std::invalid_argument("DenseSlamOptions: max_frames_extrapolated must be >= 0");
  }
}

DenseSlam::DenseSlam(const geometry::PinholeCamera& camera, DenseSlamOptions options)
    : camera_(camera),
      options_(options),
      tracker_(options.tracker),
      refiner_(RefinerOptions(options)),
      loop_registrar_(LocalLoopTrackerOptions(options.tracker, options.local_loop)),
      map_(options.map) {
  options_.Check();
  if (auto why = camera_.Validate()) {
    throw std::invalid_argument("DenseSlam: invalid camera: " + *why);
  }
  if (!camera_.distortion().IsZero()) {
    throw std::invalid_argument(
        "DenseSlam: the camera has lens distortion; the dense module needs undistorted images");
  }
}

PredictionOptions DenseSlam::Prediction(TimeFilter mode) const {
  PredictionOptions po;
  po.mode = mode;
  po.max_depth = options_.prediction_max_depth;
  return po;
}

void DenseSlam::PredictForTracking(const geometry::SE3& T_world_cam) {
  // A loaded map is all "seen".
  PredictionOptions po = Prediction(localize_ ? TimeFilter::kAll : TimeFilter::kActive);
  if (options_.stable_tracking_coverage > 0.0f) {
    po.min_confidence = options_.map.c_stable;
    predictor_.Predict(map_, camera_, T_world_cam, frame_, po, &last_prediction_);
    const double pixels = static_cast<double>(camera_.width()) * camera_.height();
    if (static_cast<double>(last_prediction_.ValidPixels()) >=
        options_.stable_tracking_coverage * pixels) {
      return;
    }
    po.min_confidence = 0.0f;
  }
  predictor_.Predict(map_, camera_, T_world_cam, frame_, po, &last_prediction_);
}

geometry::SE3 DenseSlam::PredictedPose(const std::optional<geometry::SE3>& T_world_init) const {
  if (T_world_init) return *T_world_init;
  geometry::SE3 guess = T_world_last_;
  const int gap = frame_ - last_tracked_frame_;
  if (UseVelocity()) {
    for (int k = 0; k < gap; ++k) guess = guess * *velocity_;
  }
  return guess;
}

bool DenseSlam::UseVelocity() const {
  return options_.constant_velocity_prior && velocity_.has_value() &&
         frame_ - last_tracked_frame_ - 1 <= options_.max_frames_extrapolated;
}

TrackingResult DenseSlam::TrackWithFallbacks(const InputFrame& input,
                                             const std::optional<geometry::SE3>& T_world_init,
                                             TrackingInit* init) const {
  auto track = [&](const geometry::SE3& guess) {
    return tracker_.Track(input, last_prediction_, T_world_last_, guess, camera_);
  };
  if (T_world_init) {
    *init = TrackingInit::kCaller;
    return refiner_.Track(input, last_prediction_, T_world_last_, *T_world_init, camera_);
  }
  const bool use_velocity = UseVelocity();
  TrackingResult first;
  if (use_velocity) {
    first = track(PredictedPose(std::nullopt));
    *init = TrackingInit::kVelocity;
    if (first.ok || !options_.retry_from_previous_pose) return first;
  }
  TrackingResult still = track(T_world_last_);
  if (still.ok) {
    *init = TrackingInit::kPrevious;
    return still;
  }
  if (!use_velocity) first = still;
  if (options_.constant_velocity_prior && !use_velocity && options_.bootstrap_forward_steps > 0) {
    // No motion known: a small search over forward/backward motion along the optical axis (the
    // dominant motion of a car or a walking person); coarse multi-hypothesis start as in DSO.
    std::optional<TrackingResult> best;
    for (int k = 1; k <= options_.bootstrap_forward_steps; ++k) {
      for (int sign : {1, -1}) {
        const geometry::Vec3 t(0.0, 0.0, sign * k * options_.bootstrap_forward_step_m);
        const TrackingResult r = track(T_world_last_ * geometry::SE3(geometry::SO3(), t));
        if (r.ok && (!best || r.icp_inliers > best->icp_inliers)) best = r;
      }
    }
    if (best) {
      *init = TrackingInit::kBootstrap;
      return *best;
    }
  }
  *init = TrackingInit::kNone;
  return first;
}

DenseFrameResult DenseSlam::Process(const cv::Mat& image, const cv::Mat& depth,
                                    const std::optional<geometry::SE3>& T_world_init, bool track,
                                    bool try_local_loop) {
  DenseFrameResult res;
  res.frame = frame_;
  if (options_.skip_repeated_depth && map_.size() > 0 && SameBits(depth, last_depth_)) {
    res.repeated_depth = true;
    res.T_world_cam = PredictedPose(T_world_init);
    res.failure =
        "depth identical to the previous frame (repeated sensor frame): pose predicted, "
        "not tracked or fused";
    res.surfels = map_.size();
    ++frame_;
    return res;
  }
  if (awaiting_placement_) {
    if (!T_world_init) {
      res.T_world_cam = T_world_last_;
      res.failure = "loaded map: waiting for a pose in it (relocalisation)";
      res.surfels = map_.size();
      ++frame_;
      return res;
    }
    PlaceInLoadedMap(*T_world_init);
  }
  last_depth_ = depth.clone();
  auto t0 = std::chrono::steady_clock::now();
  const InputFrame input = Preprocess(image, depth, camera_, options_.preprocess);
  res.ms_preprocess = MsSince(t0);

  const geometry::SE3 guess = T_world_init.value_or(T_world_last_);
  if (map_.size() == 0) {
    // Nothing to track against: the frame defines the map (if it has any depth).
    res.T_world_cam = guess;
    res.tracked = input.valid_pixels > 0;
    if (!res.tracked) res.failure = "no valid depth to start the map";
  } else if (!track && T_world_init) {
    res.T_world_cam = *T_world_init;
    res.failure = "not tracked: fused at the caller's pose";
  } else {
    t0 = std::chrono::steady_clock::now();
    res.tracking = TrackWithFallbacks(input, T_world_init, &res.init);
    res.ms_tracking = MsSince(t0);
    res.tracked = res.tracking.ok;
    res.failure = res.tracking.failure;
    res.T_world_cam = res.tracking.T_world_cam;
  }
  const bool fuse_anyway = !res.tracked && T_world_init &&
                           (options_.fuse_at_caller_pose || !track) && input.valid_pixels > 0;
  if (fuse_anyway) res.T_world_cam = *T_world_init;

  const bool loop_frame = options_.local_loop.enabled && try_local_loop && !localize_ &&
                          map_.size() > 0 && frame_ % options_.local_loop.every_n_frames == 0;
  if ((res.tracked || fuse_anyway) && loop_frame) TryLocalLoop(&res);
  if (res.tracked || fuse_anyway) FuseAndPredict(input, &res);
  res.surfels = map_.size();
  ++frame_;
  return res;
}

void DenseSlam::FuseAndPredict(const InputFrame& input, DenseFrameResult* res) {
  const bool index_map_current = index_map_current_;
  index_map_current_ = false;
  if (!localize_) {
    // Fusion needs the index map of all active surfels at the tracked pose.
    auto t0 = std::chrono::steady_clock::now();
    if (!index_map_current) {
      predictor_.Predict(map_, camera_, res->T_world_cam, frame_, Prediction(TimeFilter::kActive),
                         &index_map_);
    }
    res->ms_prediction += MsSince(t0);
    t0 = std::chrono::steady_clock::now();
    res->fusion = Fuse(map_, input, index_map_, camera_, res->T_world_cam, frame_, options_.fusion);
    res->ms_fusion = MsSince(t0);
    res->fused = true;
    ++fused_frames_;
  }
  if (last_tracked_frame_ >= 0) {
    // Per-frame motion; spread evenly over the frames that failed in between.
    const geometry::SE3 step = T_world_last_.Inverse() * res->T_world_cam;
    const int gap = frame_ - last_tracked_frame_;
    velocity_ = gap == 1 ? step : geometry::SE3::Exp(step.Log() / gap);
  }
  last_tracked_frame_ = frame_;
  T_world_last_ = res->T_world_cam;
  const auto t0 = std::chrono::steady_clock::now();
  PredictForTracking(T_world_last_);
  res->ms_prediction += MsSince(t0);
  res->surfels_in_view = last_prediction_.surfels_visited;
}

void DenseSlam::ContinueFrom(SurfelMap map, int now, bool localize) {
  if (frame_ != 0 || map_.size() > 0) {
    throw std::logic_error("dense: ContinueFrom needs a system that has processed no frame");
  }
  if (now < 0) throw std::invalid_argument("dense: a loaded map's clock cannot be negative");
  map_ = std::move(map);
  frame_ = now;
  awaiting_placement_ = map_.size() > 0;
  localize_ = localize;
}

void DenseSlam::PlaceInLoadedMap(const geometry::SE3& T_world_cam) {
  awaiting_placement_ = false;
  T_world_last_ = T_world_cam;
  if (!localize_) {
    predictor_.Predict(map_, camera_, T_world_cam, frame_, Prediction(TimeFilter::kAll),
                       &index_map_);
    ReactivateSeen(index_map_, frame_, &map_);
  }
  PredictForTracking(T_world_cam);
}

void DenseSlam::TryLocalLoop(DenseFrameResult* res) {
  const auto t0 = std::chrono::steady_clock::now();
  const LocalLoopOptions& lo = options_.local_loop;
  LocalLoopResult& r = res->local_loop;
  const geometry::SE3 T = res->T_world_cam;
  predictor_.Predict(map_, camera_, T, frame_, Prediction(TimeFilter::kInactive),
                     &inactive_prediction_);
  const double pixels = static_cast<double>(camera_.width()) * camera_.height();
  r.inactive_coverage = static_cast<double>(inactive_prediction_.ValidPixels()) / pixels;
  r.outcome = LocalLoopOutcome::kNoInactiveModel;
  if (r.inactive_coverage < lo.min_inactive_coverage) {
    r.ms = MsSince(t0);
    return;
  }
  // Fusion reuses it unless the loop reactivates or bends surfels.
  predictor_.Predict(map_, camera_, T, frame_, Prediction(TimeFilter::kActive), &index_map_);
  index_map_current_ = true;
  const InputFrame active = PredictionAsInput(index_map_, camera_, options_.preprocess);
  r.registration = loop_registrar_.Track(active, inactive_prediction_, T, T, camera_);
  r.outcome = LocalLoopOutcome::kRegistrationFailed;
  r.detail = r.registration.failure;
  if (!r.registration.ok) {
    r.ms = MsSince(t0);
    return;
  }
  const std::vector<DeformationConstraint> constraints =
      LocalLoopConstraints(index_map_, inactive_prediction_, T, r.registration.T_world_cam, frame_,
                           lo.grid_step_px, &r.correction_m);
  r.constraints = constraints.size() / 2;
  r.detail.clear();
  if (r.correction_m >= lo.min_correction_m) {
    auto graph = std::make_shared<DeformationGraph>(lo.graph);
    graph->SampleFromMap(map_);  // the map has surfels in view, so more than k + 1
    r.deformation = graph->Optimize(constraints);
    if (!r.deformation.accepted) {
      r.outcome = LocalLoopOutcome::kRejected;
      r.detail = r.deformation.reason;
      r.ms = MsSince(t0);
      return;
    }
    // Handles go stale once the bend re-buckets the surfels: reactivate first.
    index_map_current_ = false;
    r.reactivated = ReactivateSeen(inactive_prediction_, frame_, &map_);
    Deform(*graph);
    res->T_world_cam = r.registration.T_world_cam;
    res->local_loop_graph = std::move(graph);
    r.outcome = LocalLoopOutcome::kDeformed;
  } else {
    index_map_current_ = false;
    r.reactivated = ReactivateSeen(inactive_prediction_, frame_, &map_);
    r.outcome = LocalLoopOutcome::kAligned;
  }
  r.ms = MsSince(t0);
}

void DenseSlam::Deform(const DeformationGraph& graph) {
  if (!graph.deformed()) return;
  graph.DeformMap(map_);
  if (last_tracked_frame_ >= 0) {
    T_world_last_ = graph.DeformPose(T_world_last_, last_tracked_frame_);
    PredictForTracking(T_world_last_);
  }
  velocity_.reset();  // the motion across the bend is not a motion of the camera
}

}  // namespace hsdslam::dense
