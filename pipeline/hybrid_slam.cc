#include "pipeline/hybrid_slam.h"

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "dense/surfel_map_io.h"
#include "geometry/so3.h"
#include "io/binary_archive.h"

namespace hsdslam::pipeline {

namespace {

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

std::string LoopOutcomeName(LoopOutcome outcome) {
  switch (outcome) {
    case LoopOutcome::kDeformed:
      return "deformed";
    case LoopOutcome::kDeformationOff:
      return "deformation-off";
    case LoopOutcome::kNoSamples:
      return "no-samples";
    case LoopOutcome::kNoGraph:
      return "no-graph";
    case LoopOutcome::kRejected:
      return "rejected";
  }
  return "?";
}

std::string HybridModeName(HybridMode mode) {
  switch (mode) {
    case HybridMode::kO:
      return "O";
    case HybridMode::kH:
      return "H";
    case HybridMode::kHL:
      return "H+L";
    case HybridMode::kDense:
      return "dense";
    case HybridMode::kSparse:
      return "sparse";
  }
  return "unknown";
}

std::optional<HybridMode> ParseHybridMode(const std::string& name) {
  std::string n = name;
  std::transform(n.begin(), n.end(), n.begin(), [](unsigned char c) { return std::tolower(c); });
  if (n == "hl") n = "h+l";
  for (HybridMode m :
       {HybridMode::kO, HybridMode::kH, HybridMode::kHL, HybridMode::kDense, HybridMode::kSparse}) {
    std::string candidate = HybridModeName(m);
    std::transform(candidate.begin(), candidate.end(), candidate.begin(),
                   [](unsigned char c) { return std::tolower(c); });
    if (candidate == n) return m;
  }
  return std::nullopt;
}

std::string PoseSourceName(PoseSource s) {
  switch (s) {
    case PoseSource::kDense:
      return "dense";
    case PoseSource::kSparse:
      return "sparse";
    case PoseSource::kDenseOnly:
      return "dense-only";
    case PoseSource::kNone:
      return "none";
  }
  return "unknown";
}

std::string PoseReasonName(PoseReason r) {
  switch (r) {
    case PoseReason::kRefined:
      return "refined";
    case PoseReason::kCostNotLower:
      return "cost-not-lower";
    case PoseReason::kTrackingFailed:
      return "tracking-failed";
    case PoseReason::kFirstFrame:
      return "first-frame";
    case PoseReason::kNoDepth:
      return "no-depth";
    case PoseReason::kRepeatedDepth:
      return "repeated-depth";
    case PoseReason::kModeO:
      return "mode-O";
    case PoseReason::kModeSparse:
      return "mode-sparse";
    case PoseReason::kModeDense:
      return "mode-dense";
    case PoseReason::kSparseLost:
      return "sparse-lost";
    case PoseReason::kAwaitingMap:
      return "awaiting-map";
    case PoseReason::kTied:
      return "worlds-tied";
    case PoseReason::kLocalLoop:
      return "local-loop";
  }
  return "unknown";
}

dense::DeformationGraphOptions LoopDeformationOptions() {
  dense::DeformationGraphOptions o;
  o.node_every_n_surfels = 1000;
  o.max_mean_error_after = 0.05;
  o.max_relative_error_after = 0.1;
  o.max_total_cost_after = std::numeric_limits<double>::max();  // see above
  return o;
}

dense::DeformationGraphOptions LoopBendOptions(const HybridSlamOptions& options,
                                               const std::map<size_t, KeyFrameSamples>& samples) {
  dense::DeformationGraphOptions o = options.deformation;
  double sum = 0.0;
  size_t n = 0;
  for (const auto& [frame, kf] : samples) {
    for (const Eigen::Vector3d& p : kf.p_cam) sum += p.norm();
    n += kf.p_cam.size();
  }
  if (n > 0) {
    o.max_mean_error_after =
        std::max(o.max_mean_error_after, options.loop_error_per_range * sum / n);
  }
  return o;
}

KeyFrameSamples KeyFrameSamples::At(int dense_time, const geometry::SE3& T_dense_cam,
                                    std::vector<Eigen::Vector3d> p_cam) {
  KeyFrameSamples s;
  s.dense_time = dense_time;
  s.p_cam = std::move(p_cam);
  for (const Eigen::Vector3d& p : s.p_cam) s.p_dense.push_back(T_dense_cam * p);
  return s;
}

void KeyFrameSamples::Bend(const dense::DeformationGraph& graph) {
  for (Eigen::Vector3d& p : p_dense) p = graph.DeformPoint(p, static_cast<int32_t>(dense_time));
}

std::vector<dense::DeformationConstraint> LoopConstraints(
    const std::map<uint64_t, geometry::SE3>& T_sparse_kf_by_id,
    const std::map<uint64_t, size_t>& frame_of_keyframe,
    const std::map<size_t, KeyFrameSamples>& samples_by_frame,
    const geometry::SE3& T_dense_sparse) {
  std::vector<dense::DeformationConstraint> out;
  for (const auto& [id, T_sparse_kf] : T_sparse_kf_by_id) {
    const auto f = frame_of_keyframe.find(id);
    if (f == frame_of_keyframe.end()) continue;
    const auto s = samples_by_frame.find(f->second);
    if (s == samples_by_frame.end()) continue;
    const geometry::SE3 T_target = T_dense_sparse * T_sparse_kf;
    const KeyFrameSamples& k = s->second;
    for (size_t i = 0; i < k.p_cam.size() && i < k.p_dense.size(); ++i) {
      out.push_back(dense::DeformationConstraint::Point(
          k.p_dense[i], static_cast<int32_t>(k.dense_time), T_target * k.p_cam[i]));
    }
  }
  return out;
}

dense::DenseSlamOptions HybridDenseOptions() {
  dense::DenseSlamOptions o;
  // The sparse pose is trusted where the dense alignment fails (which includes moving the sparse
  // pose beyond the tracker's jump limits), so a frame is always fused where its output pose says.
  o.fuse_at_caller_pose = true;
  // Refinement that never hurts: the dense pose replaces the sparse one only when it does not
  // raise the joint cost against the model (and passes the gates).
  o.refine_only_if_lower_cost = true;
  return o;
}

sparse::SparseSlamOptions HybridSparseOptions() {
  sparse::SparseSlamOptions o;
  o.global_ba_merge_frames = 20;
  return o;
}

void HybridSlamOptions::Check() const {
  sparse.Check();
  dense.Check();
  deformation.Check();
  if (!dense.fuse_at_caller_pose || !dense.refine_only_if_lower_cost) {
    throw std::invalid_argument(
        "pipeline: the hybrid system needs dense.fuse_at_caller_pose and "
        "dense.refine_only_if_lower_cost (see HybridDenseOptions)");
  }
  if (constraint_grid_cols < 1 || constraint_grid_rows < 1) {
    throw std::invalid_argument("pipeline: the constraint grid needs at least 1 x 1 cells");
  }
  if (!(loop_error_per_range >= 0.0 && loop_error_per_range < 1.0)) {
    throw std::invalid_argument("pipeline: loop_error_per_range must be in [0, 1)");
  }
}

HybridSlam::HybridSlam(const geometry::PinholeCamera& camera, double baseline,
                       std::shared_ptr<const sparse::Vocabulary> vocabulary,
                       HybridSlamOptions options)
    : options_(std::move(options)), camera_(camera) {
  options_.Check();
  // Local loops bend the map: only the modes whose loops may do so try them.
  const bool loops_bend = options_.deform_on_loops &&
                          (options_.mode == HybridMode::kHL || options_.mode == HybridMode::kDense);
  if (!loops_bend) options_.dense.local_loop.enabled = false;
  dense_ = std::make_unique<dense::DenseSlam>(camera, options_.dense);
  sparse_ = std::make_unique<sparse::SparseSlam>(camera, baseline, std::move(vocabulary),
                                                 options_.sparse);
  // Called from the loop-closing thread: queue, handle on the caller's thread.
  sparse_->SetLoopObserver([this](const sparse::LoopEvent& e) {
    std::lock_guard<std::mutex> lock(events_mutex_);
    events_.push_back(e);
  });
}

HybridSlam::~HybridSlam() {
  // The sparse threads may still publish: stop them before the queue goes.
  sparse_.reset();
}

std::vector<sparse::LoopEvent> HybridSlam::TakeLoopEvents() {
  std::lock_guard<std::mutex> lock(events_mutex_);
  std::vector<sparse::LoopEvent> out(events_.begin(), events_.end());
  events_.clear();
  return out;
}

std::vector<Eigen::Vector3d> HybridSlam::SampleDepth(const cv::Mat& depth) const {
  std::vector<Eigen::Vector3d> out;
  if (depth.empty() || depth.type() != CV_32FC1) return out;
  const int cols = options_.constraint_grid_cols, rows = options_.constraint_grid_rows;
  const float max_depth = options_.dense.preprocess.max_depth;
  for (int gy = 0; gy < rows; ++gy) {
    for (int gx = 0; gx < cols; ++gx) {
      // The first valid pixel of a coarse raster scan around the cell centre.
      const int cu = (2 * gx + 1) * depth.cols / (2 * cols);
      const int cv_ = (2 * gy + 1) * depth.rows / (2 * rows);
      const int r = std::max(1, std::min(depth.cols / cols, depth.rows / rows) / 4);
      bool found = false;
      for (int dv = -r; dv <= r && !found; dv += std::max(1, r / 4)) {
        for (int du = -r; du <= r && !found; du += std::max(1, r / 4)) {
          const int u = cu + du, v = cv_ + dv;
          if (u < 0 || v < 0 || u >= depth.cols || v >= depth.rows) continue;
          const float z = depth.at<float>(v, u);
          if (!(std::isfinite(z) && z > 0.0f && z <= max_depth)) continue;
          out.push_back(camera_.Unproject(geometry::Vec2(u, v), z));
          found = true;
        }
      }
    }
  }
  return out;
}

std::optional<sparse::PreparedFrame> HybridSlam::PrepareSparse(const cv::Mat& gray,
                                                               const cv::Mat& depth, size_t index,
                                                               double timestamp) const {
  if (options_.mode == HybridMode::kDense) return std::nullopt;
  return sparse_->Prepare(gray, depth, index, timestamp);
}

HybridFrameResult HybridSlam::Process(const cv::Mat& image, const cv::Mat& gray,
                                      const cv::Mat& depth, size_t index, double timestamp,
                                      std::optional<sparse::PreparedFrame> prepared) {
  HybridFrameResult res;
  res.index = index;
  res.timestamp = timestamp;
  const HybridMode mode = options_.mode;

  auto t0 = std::chrono::steady_clock::now();
  double prepare_ms = 0;  // the extraction done before, counted as this frame's work
  if (mode != HybridMode::kDense) {
    if (prepared && prepared->index == index) {
      prepare_ms = prepared->extract_ms;
      res.sparse = sparse_->ProcessFrame(std::move(*prepared));
    } else {
      res.sparse = sparse_->ProcessFrame(gray, depth, index, timestamp);
    }
  } else {
    res.sparse.index = index;
    res.sparse.timestamp = timestamp;
  }
  res.ms_sparse = prepare_ms + MsSince(t0);
  if (mode == HybridMode::kSparse) {
    ProcessSparseOnly(&res);
    results_.push_back(res);
    return res;
  }

  // Loops the sparse side closed up to now: bend the dense map (or re-anchor) before this frame's
  // pose, which is already in the corrected sparse world, meets the map.
  t0 = std::chrono::steady_clock::now();
  for (const sparse::LoopEvent& e : TakeLoopEvents()) {
    HybridLoopRecord record;
    HandleLoop(e, index, &record);
    loops_.push_back(record);
    ++res.loops_applied;
  }
  if (res.loops_applied > 0 && res.sparse.T_world_cam && !loops_.back().deformed()) {
    Reanchor(*res.sparse.T_world_cam);
  }
  res.ms_loop = MsSince(t0);

  // No depth at all: the dense side sees an empty frame (it neither tracks nor fuses it).
  const cv::Mat dense_depth = depth.empty() ? cv::Mat::zeros(gray.size(), CV_32FC1) : depth;
  t0 = std::chrono::steady_clock::now();
  ProcessDense(image, dense_depth, res.loops_applied == 0, &res);
  res.ms_dense = MsSince(t0);

  if (res.sparse.T_world_cam) {
    prev_sparse_ = last_sparse_;
    last_sparse_ = *res.sparse.T_world_cam;
  }
  if (res.sparse.keyframe && (res.dense.fused || res.dense.tracked)) {
    keyframe_samples_[index] =
        KeyFrameSamples::At(res.dense.frame, res.T_world_cam, SampleDepth(dense_depth));
  }
  results_.push_back(res);
  return res;
}

void HybridSlam::ProcessSparseOnly(HybridFrameResult* res) {
  res->pose_reason = PoseReason::kModeSparse;
  if (res->sparse.T_world_cam) {
    res->T_world_cam = *res->sparse.T_world_cam;
    res->pose_source = PoseSource::kSparse;
  } else {
    res->T_world_cam = results_.empty() ? geometry::SE3() : results_.back().T_world_cam;
    res->pose_source = PoseSource::kNone;
  }
}

void HybridSlam::ProcessDense(const cv::Mat& image, const cv::Mat& depth, bool try_local_loop,
                              HybridFrameResult* res) {
  const HybridMode mode = options_.mode;
  const bool has_map = dense_->map().size() > 0;
  // The sparse tracker's first pose after the dense map began (a late start): tie the worlds at
  // this frame through the dense tracker's own estimate, so that later sparse poses land where
  // the map is (T_dense_sparse = T_dense_cam * T_sparse_cam^-1).
  const bool tie_now = res->sparse.T_world_cam && !worlds_tied_ && has_map;
  if (res->sparse.T_world_cam && !has_map) worlds_tied_ = true;  // both start here

  std::optional<geometry::SE3> init;
  if (res->sparse.T_world_cam && !tie_now) init = T_dense_sparse_ * *res->sparse.T_world_cam;
  res->dense =
      dense_->Process(image, depth, init, /*track=*/mode != HybridMode::kO, try_local_loop);
  const dense::DenseFrameResult& d = res->dense;
  if (d.local_loop_graph) FollowLocalLoop(*d.local_loop_graph, res);
  if (tie_now) {
    T_dense_sparse_ = d.T_world_cam * res->sparse.T_world_cam->Inverse();
    worlds_tied_ = true;
  }
  res->T_world_cam = d.T_world_cam;
  if (init) res->T_sparsecam_cam = init->Inverse() * d.T_world_cam;
  if (!init) {
    res->pose_source = d.tracked ? PoseSource::kDenseOnly : PoseSource::kNone;
    res->pose_reason = tie_now                        ? PoseReason::kTied
                       : dense_->awaiting_placement() ? PoseReason::kAwaitingMap
                       : d.repeated_depth             ? PoseReason::kRepeatedDepth
                       : mode == HybridMode::kDense   ? PoseReason::kModeDense
                                                      : PoseReason::kSparseLost;
    if (!has_map && d.tracked) res->pose_reason = PoseReason::kFirstFrame;
    return;
  }
  if (d.local_loop_graph) {  // the map was bent onto an older pass: the pose moved with it
    res->pose_source = PoseSource::kDense;
    res->pose_reason = PoseReason::kLocalLoop;
    return;
  }
  if (d.tracked && has_map && mode != HybridMode::kO) {
    res->pose_source = PoseSource::kDense;
    res->pose_reason = PoseReason::kRefined;
    return;
  }
  res->T_world_cam = *init;
  res->T_sparsecam_cam = geometry::SE3();
  res->pose_source = PoseSource::kSparse;
  if (!has_map) {
    res->pose_reason = d.tracked ? PoseReason::kFirstFrame : PoseReason::kNoDepth;
  } else if (mode == HybridMode::kO) {
    res->pose_reason = d.fused ? PoseReason::kModeO : PoseReason::kNoDepth;
  } else if (d.repeated_depth) {
    res->pose_reason = PoseReason::kRepeatedDepth;
  } else if (d.tracking.why == dense::TrackingFailure::kCostNotLower) {
    res->pose_reason = PoseReason::kCostNotLower;
  } else if (d.tracking.why == dense::TrackingFailure::kBadInput && !d.fused) {
    res->pose_reason = PoseReason::kNoDepth;
  } else {
    res->pose_reason = PoseReason::kTrackingFailed;
  }
}

void HybridSlam::BendKept(const dense::DeformationGraph& graph) {
  // The trajectory so far bends with the map (each pose by its dense frame time).
  for (HybridFrameResult& r : results_) {
    r.T_world_cam = graph.DeformPose(r.T_world_cam, r.dense.frame);
  }
  for (auto& [frame, s] : keyframe_samples_) s.Bend(graph);
}

void HybridSlam::FollowLocalLoop(const dense::DeformationGraph& graph, HybridFrameResult* res) {
  BendKept(graph);
  // The sparse world did not move: later sparse poses must land where the bent map now is.
  if (res->sparse.T_world_cam && worlds_tied_) {
    T_dense_sparse_ = res->dense.T_world_cam * res->sparse.T_world_cam->Inverse();
  }
}

void HybridSlam::Reanchor(const geometry::SE3& T_sparse_cam_now) {
  if (!last_sparse_) return;
  // The uncorrected pose of this frame, predicted with the last sparse motion.
  geometry::SE3 predicted = *last_sparse_;
  if (prev_sparse_) predicted = predicted * (prev_sparse_->Inverse() * *last_sparse_);
  // Sparse world jump J: T_now = J * T_predicted. The dense world stays put.
  const geometry::SE3 J = T_sparse_cam_now * predicted.Inverse();
  T_dense_sparse_ = T_dense_sparse_ * J.Inverse();
}

void HybridSlam::HandleLoop(const sparse::LoopEvent& event, size_t frame_index,
                            HybridLoopRecord* record) {
  const auto t0 = std::chrono::steady_clock::now();
  record->frame_index = frame_index;
  record->loop_keyframe_frame = event.frame_index;
  record->matched_frame = event.matched_frame_index;
  record->stage = event.stage;
  if (!options_.deform_on_loops || options_.mode != HybridMode::kHL) {
    record->outcome = LoopOutcome::kDeformationOff;
    record->detail = "mode " + HybridModeName(options_.mode);
    record->ms = MsSince(t0);
    return;
  }
  // Surface-to-surface constraints: each keyframe's depth samples, from where the dense map has
  // them (the keyframe's dense pose) to where the corrected sparse pose puts them.
  std::map<uint64_t, size_t> frame_of_keyframe;
  for (const sparse::KeyFramePose& k : sparse_->KeyFramePoses()) {
    if (!loaded_keyframes_.contains(k.id)) frame_of_keyframe[k.id] = k.frame_index;
  }
  const std::vector<dense::DeformationConstraint> constraints = LoopConstraints(
      event.keyframe_T_world_cam, frame_of_keyframe, keyframe_samples_, T_dense_sparse_);
  record->constraints = constraints.size();
  if (constraints.empty()) {
    record->outcome = LoopOutcome::kNoSamples;
    record->ms = MsSince(t0);
    return;
  }
  dense::DeformationGraph graph(LoopBendOptions(options_, keyframe_samples_));
  try {
    graph.SampleFromMap(dense_->map());
  } catch (const std::invalid_argument& e) {
    record->outcome = LoopOutcome::kNoGraph;
    record->detail = e.what();
    record->ms = MsSince(t0);
    return;
  }
  record->nodes = graph.NumNodes();
  const dense::DeformationResult result = graph.Optimize(constraints);
  record->mean_error_before_m = result.mean_error_before;
  record->mean_error_after_m = result.mean_error_after;
  if (!result.accepted) {
    record->outcome = LoopOutcome::kRejected;
    record->detail = result.reason;
    record->ms = MsSince(t0);
    return;
  }
  dense_->Deform(graph);
  BendKept(graph);
  record->outcome = LoopOutcome::kDeformed;
  record->ms = MsSince(t0);
}

void HybridSlam::Finish() {
  sparse_->Finish();
  // A loop (or its global BA) may have been published after the last frame: bend the map with it
  // so that map.ply matches the final trajectory.
  for (const sparse::LoopEvent& e : TakeLoopEvents()) {
    HybridLoopRecord record;
    HandleLoop(e, results_.empty() ? 0 : results_.back().index, &record);
    loops_.push_back(record);
  }
  size_t refined = 0;
  for (const HybridFrameResult& r : results_) refined += r.pose_source == PoseSource::kDense;
  const SettleOnFinalPoses settle = options_.settle_on_final_poses;
  if (settle == SettleOnFinalPoses::kAlways ||
      (settle == SettleOnFinalPoses::kWhenMostlySparse && 2 * refined <= results_.size())) {
    Settle();
  }
}

void HybridSlam::Settle() {
  const HybridMode mode = options_.mode;
  if (mode == HybridMode::kSparse || mode == HybridMode::kDense || results_.empty()) return;
  if (!worlds_tied_ || settled_) return;
  settled_ = true;
  if (mode == HybridMode::kHL && options_.deform_on_loops) {
    // The map follows the final keyframe poses: a loop event whose "corrected" poses are those.
    sparse::LoopEvent event;
    event.stage = sparse::LoopEvent::Stage::kGlobalBA;
    for (const sparse::KeyFramePose& k : sparse_->KeyFramePoses()) {
      event.keyframe_T_world_cam[k.id] = k.T_world_cam;
    }
    settle_.emplace();
    HandleLoop(event, results_.back().index, &*settle_);
  }
  const bool keep = options_.settled_refinement == SettledRefinement::kKeep;
  // Bent onto them, the map and its poses agree with the final keyframes already.
  if (keep && settle_ && settle_->deformed()) return;
  std::map<size_t, geometry::SE3> final_by_frame;
  for (const sparse::TrajectoryEntry& e : sparse_->Trajectory()) {
    if (e.tracked) final_by_frame[e.index] = e.T_world_cam;
  }
  // The frame's final sparse pose, in the dense world as the worlds are tied now (with the dense
  // refinement the frame got, kKeep). Frames without a sparse pose keep theirs.
  for (HybridFrameResult& r : results_) {
    const auto f = final_by_frame.find(r.index);
    if (!r.sparse.T_world_cam || !r.T_sparsecam_cam || f == final_by_frame.end()) continue;
    r.T_world_cam = T_dense_sparse_ * f->second;
    if (keep) r.T_world_cam = r.T_world_cam * *r.T_sparsecam_cam;
    ++settled_frames_;
  }
}

namespace {
constexpr io::Magic kWorldTieMagic = {'H', 'S', 'D', 'H', 'Y', 'B', 'R', '1'};
constexpr uint32_t kWorldTieVersion = 1;
}  // namespace

void HybridSlam::SaveMap(const std::filesystem::path& dir) const {
  sparse_->SaveMap(dir / "sparse.map");
  dense::SaveSurfelMap(dir / "surfels.map", dense_->map(), dense_->frames());
  io::ByteWriter w;
  w.Put<uint8_t>(worlds_tied_ ? 1 : 0);
  io::PutPose(w, T_dense_sparse_);
  io::WriteArchive(dir / "hybrid.map", kWorldTieMagic, kWorldTieVersion, w.bytes());
}

void HybridSlam::LoadMap(const std::filesystem::path& dir, bool localize) {
  if (options_.mode == HybridMode::kDense) {
    throw std::invalid_argument(
        "pipeline: mode dense cannot continue a saved map (nothing "
        "relocalises it); use H+L, H or O");
  }
  if (!results_.empty()) throw std::logic_error("pipeline: LoadMap before the first frame");
  const std::filesystem::path tie_file = dir / "hybrid.map";
  const std::vector<uint8_t> payload = io::ReadArchive(tie_file, kWorldTieMagic, kWorldTieVersion);
  io::ByteReader r(payload, tie_file);
  const bool tied = r.Get<uint8_t>() != 0;
  const geometry::SE3 T_dense_sparse = io::GetPose(r);
  r.ExpectEnd();
  sparse_->LoadMap(dir / "sparse.map", localize);
  if (options_.mode != HybridMode::kSparse) {
    dense::LoadedSurfelMap loaded = dense::LoadSurfelMap(dir / "surfels.map");
    dense_->ContinueFrom(std::move(loaded.map), loaded.now, localize);
  }
  T_dense_sparse_ = T_dense_sparse;
  worlds_tied_ = tied;
  for (const sparse::KeyFramePose& k : sparse_->KeyFramePoses()) loaded_keyframes_.insert(k.id);
}

std::vector<geometry::SE3> HybridSlam::Poses() const {
  std::vector<geometry::SE3> out;
  out.reserve(results_.size());
  for (const HybridFrameResult& r : results_) out.push_back(r.T_world_cam);
  return out;
}

}  // namespace hsdslam::pipeline
