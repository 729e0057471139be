#include "pipeline/slam_systems.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <fstream>

#include "dense/render.h"
#include "dense/surfel_export.h"
#include "dense/surfel_map_io.h"
#include "io/error.h"
#include "io/ply.h"
#include "io/timing.h"
#include "io/trajectory.h"

namespace hsdslam::pipeline {

namespace fs = std::filesystem;

namespace {

// A frames.csv / loops.csv field: commas would split it.
std::string CsvField(std::string s) {
  std::replace(s.begin(), s.end(), ',', ';');
  return s.empty() ? "-" : s;
}

std::string Ms(double ms) { return fmt::format("{:.3f}", ms); }

nlohmann::json VocabularyJson(const VocabularyChoice& v) {
  return {{"origin", v.origin}, {"words", v.vocabulary->NumWords()}, {"build_ms", v.ms}};
}

// Stable surfels from the last pose, and from above (up = the first camera's -y).
void WriteRenders(const dense::SurfelMap& map, const geometry::PinholeCamera& camera,
                  const geometry::SE3& T_first, const geometry::SE3& T_last, const fs::path& out) {
  dense::WritePng(out / "render_final.png", dense::RenderView(map, camera, T_last, {}));
  const Eigen::Vector3d up = T_first.RotationMatrix() * Eigen::Vector3d(0, -1, 0);
  const dense::BirdseyeView top = dense::RenderBirdseye(map, up, {});
  if (top.image.empty()) {
    spdlog::warn("no stable surfels, no bird's-eye render");
  } else {
    dense::WritePng(out / "render_birdseye.png", top.image);
  }
}

void WriteSparseLoops(const std::vector<sparse::LoopRecord>& loops, const fs::path& file) {
  std::ofstream f(file);
  if (!f) throw io::IoError(file, "cannot write");
  f << "frame,keyframe,matched_keyframe,correction_m,correction_deg,matched_frame,matches,"
       "detect_ms,correct_ms,global_ba_ms,global_ba_merged\n";
  for (const auto& l : loops) {
    f << fmt::format("{},{},{},{:.4f},{:.3f},{},{},{:.2f},{:.2f},{:.2f},{}\n", l.frame_index,
                     l.keyframe_id, l.matched_keyframe_id, l.correction_m, l.correction_deg,
                     l.matched_frame_index, l.matches, l.detect_ms, l.correct_ms, l.global_ba_ms,
                     l.global_ba_merged ? 1 : 0);
    spdlog::info("loop: frame {} (keyframe {}) -> keyframe {} (frame {}): {:.3f} m, {:.2f} deg",
                 l.frame_index, l.keyframe_id, l.matched_keyframe_id, l.matched_frame_index,
                 l.correction_m, l.correction_deg);
  }
  if (!f) throw io::IoError(file, "write failed");
}

nlohmann::json SparseLoopJson(const sparse::SparseSlam& slam, bool enabled) {
  nlohmann::json list = nlohmann::json::array();
  for (const auto& l : slam.Loops()) {
    list.push_back({{"frame", l.frame_index},
                    {"keyframe", l.keyframe_id},
                    {"matched_keyframe", l.matched_keyframe_id},
                    {"matched_frame", l.matched_frame_index},
                    {"correction_m", l.correction_m},
                    {"correction_deg", l.correction_deg},
                    {"matches", l.matches},
                    {"detect_ms", l.detect_ms},
                    {"correct_ms", l.correct_ms},
                    {"global_ba_ms", l.global_ba_ms},
                    {"global_ba_merged", l.global_ba_merged}});
  }
  const sparse::LoopClosingStats s = slam.LoopStats();
  return {
      {"enabled", enabled},
      {"loops", s.loops},
      {"keyframes_queried", s.keyframes_queried},
      {"candidates_verified", s.candidates_verified},
      {"candidates_rejected", s.candidates_rejected},
      {"rejected_implausible", s.rejected_implausible},
      {"detect_ms_mean", s.keyframes_queried > 0 ? s.detect_ms_total / s.keyframes_queried : 0.0},
      {"global_ba_runs", s.global_ba_runs},
      {"global_ba_merged", s.global_ba_merged},
      {"global_ba_aborted", s.global_ba_aborted},
      {"accepted", list}};
}

nlohmann::json MappingJson(const sparse::LocalMappingStats& ms) {
  return {{"keyframes_processed", ms.keyframes_processed},
          {"points_triangulated", ms.points_triangulated},
          {"points_culled", ms.points_culled},
          {"points_fused", ms.points_fused},
          {"keyframes_culled", ms.keyframes_culled},
          {"local_ba_runs", ms.local_ba_runs},
          {"local_ba_aborted", ms.local_ba_aborted},
          {"max_ba_keyframes", ms.max_ba_keyframes},
          {"max_ba_fixed_keyframes", ms.max_ba_fixed_keyframes},
          {"max_ba_observations", ms.max_ba_observations},
          {"edit_ms", ms.edit_ms},
          {"ba_ms", ms.ba_ms},
          {"apply_ms", ms.apply_ms}};
}

// loops.csv of the hybrid system (each sparse loop as the dense side handled it); returns the
// same as JSON for the summary.
nlohmann::json WriteHybridLoops(const std::vector<HybridLoopRecord>& records,
                                const fs::path& file) {
  std::ofstream f(file);
  if (!f) throw io::IoError(file, "cannot write");
  f << "frame,loop_keyframe_frame,matched_frame,stage,deformed,constraints,nodes,"
       "mean_error_before_m,mean_error_after_m,ms,outcome,detail\n";
  nlohmann::json loops = nlohmann::json::array();
  for (const HybridLoopRecord& l : records) {
    const std::string stage = sparse::LoopEvent::StageName(l.stage);
    const std::string outcome = LoopOutcomeName(l.outcome);
    f << fmt::format("{},{},{},{},{},{},{},{:.4f},{:.4f},{:.1f},{},{}\n", l.frame_index,
                     l.loop_keyframe_frame, l.matched_frame, stage, l.deformed() ? 1 : 0,
                     l.constraints, l.nodes, l.mean_error_before_m, l.mean_error_after_m, l.ms,
                     outcome, CsvField(l.detail));
    spdlog::info("loop ({}) at frame {}: keyframe of frame {} -> frame {}: {} {}", stage,
                 l.frame_index, l.loop_keyframe_frame, l.matched_frame, outcome, l.detail);
    loops.push_back({{"frame", l.frame_index},
                     {"loop_keyframe_frame", l.loop_keyframe_frame},
                     {"matched_frame", l.matched_frame},
                     {"stage", stage},
                     {"deformed", l.deformed()},
                     {"constraints", l.constraints},
                     {"nodes", l.nodes},
                     {"mean_error_before_m", l.mean_error_before_m},
                     {"mean_error_after_m", l.mean_error_after_m},
                     {"ms", l.ms},
                     {"outcome", outcome},
                     {"detail", l.detail}});
  }
  if (!f) throw io::IoError(file, "write failed");
  return loops;
}

std::vector<FinalPose> SparseFinal(const sparse::SparseSlam& slam) {
  std::vector<FinalPose> out;
  for (const sparse::TrajectoryEntry& e : slam.Trajectory()) {
    out.push_back({e.index, e.timestamp, e.T_world_cam, !e.tracked});
  }
  return out;
}

}  // namespace

VocabularyChoice LoadOrTrainVocabulary(const std::string& file, const io::Sequence& seq,
                                       size_t first, size_t end, size_t train_frames,
                                       const sparse::OrbExtractorOptions& orb) {
  const auto t0 = std::chrono::steady_clock::now();
  VocabularyChoice v;
  if (!file.empty()) {
    v.vocabulary = std::make_shared<sparse::Vocabulary>(sparse::Vocabulary::Load(file));
    v.origin = file;
  } else {
    const size_t n = std::min(train_frames, end - first);
    std::vector<cv::Mat> grays;
    for (size_t i = first; i < first + n; ++i) {
      try {
        grays.push_back(seq.LoadFrame(i).gray);
      } catch (const std::exception& e) {  // the runner reports the frame; training goes on
        spdlog::warn("vocabulary: frame {} unreadable: {}", i, e.what());
      }
    }
    if (grays.empty()) throw io::IoError(seq.Root(), "no readable frame to train a vocabulary on");
    const sparse::OrbExtractor extractor(orb);
    v.vocabulary = std::make_shared<sparse::Vocabulary>(
        sparse::TrainFromImages(grays, extractor, sparse::VocabularyOptions{}));
    v.origin = fmt::format("trained on frames {}-{}", first, first + n - 1);
  }
  v.ms = io::MsSince(t0);
  spdlog::info("vocabulary: {} words ({}), {:.0f} ms", v.vocabulary->NumWords(), v.origin, v.ms);
  return v;
}

// Ground truth is exact up to rendering, so it may pin the scale hard; measured sources
// (sensor, stereo, LiDAR, networks) keep ORB-SLAM's weight. On the rendered `loop` drive, w = 10
// takes the scale error from 1 % to 0.1 %, while w = 4 costs 7-Scenes' Kinect depth 5 mm of ATE
// and predicted depth 0.1 % of t_rel (docs/BENCHMARKS.md).
double DefaultDepthWeight(const std::string& depth_source) {
  return depth_source == "gt" ? 10.0 : 1.0;
}

// A network's depth (and the render's network-like channel) blurs silhouettes, so a corner there
// reads a depth between foreground and background and the map grows too large. Dropping those
// keypoints' depth took the length of three rendered loops from 1.013-1.016 x the truth to
// 0.999 with `predicted` and the town network's ATE from 0.665 to 0.582 m; measured sources keep
// every depth (7-Scenes' Kinect lost 0.2-1.2 mm of ATE with it; docs/BENCHMARKS.md).
double DefaultDepthEdge(const std::string& depth_source) {
  return depth_source == "network" || depth_source == "predicted" || depth_source == "file" ? 0.03
                                                                                            : 0.0;
}

FrameStatus SparseFrameStatus(const sparse::FrameResult& r) {
  if (r.state != sparse::TrackingState::kOk) return FrameStatus::kLost;
  return r.method == sparse::TrackingMethod::kRelocalisation ? FrameStatus::kRelocalised
                                                             : FrameStatus::kTracked;
}

// ---- sparse ----

SparseSystem::SparseSystem(const geometry::PinholeCamera& camera, double baseline,
                           VocabularyChoice vocabulary, const sparse::SparseSlamOptions& options)
    : options_(options),
      vocabulary_(std::move(vocabulary)),
      slam_(camera, baseline, vocabulary_.vocabulary, options) {}

std::vector<std::string> SparseSystem::Columns() const {
  return {"state",      "method",   "inliers",      "features",    "keyframe",
          "extract_ms", "track_ms", "local_map_ms", "keyframe_ms", "mapping_ms"};
}

FrameReport SparseSystem::Process(const io::Frame& frame, const cv::Mat& depth) {
  return Report(slam_.ProcessFrame(frame.gray, depth, frame.index, frame.timestamp));
}

std::any SparseSystem::Prepare(const io::Frame& frame, const cv::Mat& depth) const {
  return slam_.Prepare(frame.gray, depth, frame.index, frame.timestamp);
}

FrameReport SparseSystem::ProcessPrepared(const io::Frame& frame, const cv::Mat& depth,
                                          std::any prepared) {
  auto* p = std::any_cast<sparse::PreparedFrame>(&prepared);
  if (p == nullptr || p->index != frame.index) return Process(frame, depth);
  return Report(slam_.ProcessFrame(std::move(*p)));
}

FrameReport SparseSystem::Report(const sparse::FrameResult& r) {
  track_total_ms_ += r.total_ms;
  ++tracked_frames_;
  const std::string state = sparse::TrackingStateName(r.state);
  ++states_[state];
  FrameReport rep;
  rep.status = SparseFrameStatus(r);
  rep.T_world_cam = r.T_world_cam;
  rep.process_ms = r.total_ms;
  rep.warnings = r.warnings;
  rep.columns = {state,
                 sparse::TrackingMethodName(r.method),
                 std::to_string(r.inliers),
                 std::to_string(r.num_features),
                 r.keyframe ? "1" : "0",
                 Ms(r.extract_ms),
                 Ms(r.track_ms),
                 Ms(r.local_map_ms),
                 Ms(r.keyframe_ms),
                 Ms(r.mapping_ms)};
  return rep;
}

std::vector<FinalPose> SparseSystem::FinalTrajectory() const { return SparseFinal(slam_); }

void SparseSystem::WriteOutputs(const fs::path& out, nlohmann::json* summary) const {
  io::Trajectory kfs;
  for (const auto& k : slam_.KeyFramePoses()) {
    kfs.stamps.push_back(k.timestamp);
    kfs.poses.push_back(k.T_world_cam);
  }
  io::WriteTumTrajectory(out / "keyframes.tum", kfs);
  io::PointCloud cloud;
  for (const auto& p : slam_.MapPointPositions()) cloud.points.push_back(p.cast<float>());
  io::WritePly(out / "map_points.ply", cloud);
  WriteSparseLoops(slam_.Loops(), out / "loops.csv");

  nlohmann::json& s = *summary;
  s["system"] = "sparse";
  s["deterministic"] = options_.deterministic;
  s["features"] = options_.orb.num_features;
  s["depth_weight"] = options_.depth_weight;
  s["vocabulary"] = VocabularyJson(vocabulary_);
  s["states"] = states_;
  s["keyframes"] = slam_.NumKeyFrames();
  s["map_points"] = slam_.NumMapPoints();
  s["local_mapping"] = MappingJson(slam_.MappingStats());
  s["loop_closing"] = SparseLoopJson(slam_, options_.loops.enabled);
  s["tracking_fps"] = track_total_ms_ > 0 ? 1000.0 * tracked_frames_ / track_total_ms_ : 0.0;
  spdlog::info("sparse: {} keyframes, {} map points, {:.1f} frames/s", slam_.NumKeyFrames(),
               slam_.NumMapPoints(), s["tracking_fps"].get<double>());
}

namespace {

// Like the map files, the vocabulary replaces the previous one only once it is whole.
void SaveVocabulary(const sparse::Vocabulary& vocabulary, const fs::path& dir) {
  const fs::path tmp = dir / "vocabulary.voc.tmp";
  vocabulary.Save(tmp);
  fs::rename(tmp, dir / "vocabulary.voc");
}

}  // namespace

void SparseSystem::SaveMap(const fs::path& dir) const {
  slam_.SaveMap(dir / "sparse.map");
  SaveVocabulary(*vocabulary_.vocabulary, dir);
}

void SparseSystem::LoadMap(const fs::path& dir, bool localize) {
  slam_.LoadMap(dir / "sparse.map", localize);
  spdlog::info("sparse: loaded {} keyframes, {} map points from {}{}", slam_.NumKeyFrames(),
               slam_.NumMapPoints(), (dir / "sparse.map").string(),
               localize ? " (localisation only)" : "");
}

// ---- dense ----

DenseSystem::DenseSystem(const geometry::PinholeCamera& camera,
                         const dense::DenseSlamOptions& options, RenderOutputs render)
    : slam_(camera, options), render_(render) {}

std::vector<std::string> DenseSystem::Columns() const {
  return {
      "name",         "tracked", "fused",           "preprocess_ms", "tracking_ms", "prediction_ms",
      "fusion_ms",    "surfels", "surfels_in_view", "icp_inliers",   "icp_rms_m",   "rgb_inliers",
      "max_cov_diag", "init",    "failure"};
}

FrameReport DenseSystem::Process(const io::Frame& frame, const cv::Mat& depth) {
  const cv::Mat& image = frame.color.empty() ? frame.gray : frame.color;
  const dense::DenseFrameResult r = slam_.Process(image, depth);
  ++frames_;
  tracked_ += r.tracked ? 1 : 0;
  if (r.tracked && r.init != dense::TrackingInit::kNone) ++inits_[dense::TrackingInitName(r.init)];
  repeated_ += r.repeated_depth ? 1 : 0;
  FrameReport rep;
  // A repeated sensor frame is neither tracked nor fused: its pose is the prediction.
  rep.status = r.repeated_depth ? FrameStatus::kSkipped
               : r.tracked      ? FrameStatus::kTracked
                                : FrameStatus::kLost;
  rep.T_world_cam = r.T_world_cam;
  rep.process_ms = r.ms_preprocess + r.ms_tracking + r.ms_prediction + r.ms_fusion;
  poses_.push_back({frame.index, frame.timestamp, r.T_world_cam, !r.tracked});
  t_track_.push_back(r.ms_tracking);
  t_fuse_.push_back(r.ms_fusion);
  t_pred_.push_back(r.ms_prediction);
  t_total_.push_back(rep.process_ms);
  const dense::TrackingResult& t = r.tracking;
  rep.columns = {CsvField(frame.name),
                 r.tracked ? "1" : "0",
                 r.fused ? "1" : "0",
                 Ms(r.ms_preprocess),
                 Ms(r.ms_tracking),
                 Ms(r.ms_prediction),
                 Ms(r.ms_fusion),
                 std::to_string(r.surfels),
                 std::to_string(r.surfels_in_view),
                 std::to_string(t.icp_inliers),
                 fmt::format("{:.5f}", t.icp_rms),
                 std::to_string(t.rgb_inliers),
                 fmt::format("{:.3g}", t.max_cov_diag),
                 dense::TrackingInitName(r.init),
                 CsvField(r.failure)};
  if (!r.tracked) spdlog::debug("frame {}: tracking failed: {}", frame.index, r.failure);
  return rep;
}

void DenseSystem::WriteOutputs(const fs::path& out, nlohmann::json* summary) const {
  const io::PointCloud cloud = dense::StableSurfelCloud(slam_.map());
  io::WritePly(out / "map.ply", cloud);
  if (render_.enabled && !poses_.empty()) {
    WriteRenders(slam_.map(), slam_.camera(), poses_.front().T_world_cam, poses_.back().T_world_cam,
                 out);
  }
  nlohmann::json& s = *summary;
  s["system"] = "dense";
  s["depth_noise"] = slam_.options().fusion.noise.Describe();
  s["stable_confidence"] = slam_.options().map.c_stable;
  s["depth_cutoff_m"] = slam_.options().preprocess.max_depth;
  s["stable_tracking_coverage"] = slam_.options().stable_tracking_coverage;
  s["early_refusal_cov_factor"] = slam_.options().tracker.early_refusal_cov_factor;
  s["early_refusal_jump_factor"] = slam_.options().tracker.early_refusal_jump_factor;
  s["tracked"] = tracked_;
  s["failed"] = frames_ - tracked_ - repeated_;  // repeated depth frames are not failures
  s["surfels"] = slam_.map().size();
  s["stable_surfels"] = cloud.size();
  s["tracked_from"] = inits_;
  s["repeated_depth_frames"] = repeated_;
  const double med = io::Median(t_total_);
  s["median_ms"] = {{"tracking", io::Median(t_track_)},
                    {"prediction", io::Median(t_pred_)},
                    {"fusion", io::Median(t_fuse_)},
                    {"total", med}};
  s["median_fps"] = med > 0 ? 1000.0 / med : 0.0;
  spdlog::info("dense: {} frames, {} tracked, {} surfels ({} stable), median {:.1f} ms/frame",
               frames_, tracked_, slam_.map().size(), cloud.size(), med);
}

void DenseSystem::SaveMap(const fs::path& dir) const {
  dense::SaveSurfelMap(dir / "surfels.map", slam_.map(), slam_.frames());
}

// ---- hybrid ----

HybridSystem::HybridSystem(const io::Sequence& seq, double baseline, VocabularyChoice vocabulary,
                           const HybridSlamOptions& options, RenderOutputs render)
    : seq_(seq),
      vocabulary_(std::move(vocabulary)),
      slam_(seq.Camera(), baseline, vocabulary_.vocabulary, options),
      render_(render) {}

std::vector<std::string> HybridSystem::Columns() const {
  return {"sparse_state",
          "pose_source",
          "pose_reason",
          "dense_tracked",
          "fused",
          "keyframe",
          "loops",
          "sparse_ms",
          "dense_ms",
          "dense_tracking_ms",
          "dense_prediction_ms",
          "dense_fusion_ms",
          "loop_ms",
          "surfels",
          "dense_failure",
          "dense_constrained_dims",
          "dense_max_cov_diag",
          "dense_relative_information",
          "local_loop",
          "local_loop_ms",
          "local_loop_inactive_share",
          "local_loop_max_cov_diag",
          "local_loop_correction_m"};
}

std::any HybridSystem::Prepare(const io::Frame& frame, const cv::Mat& depth) const {
  auto p = slam_.PrepareSparse(frame.gray, depth, frame.index, frame.timestamp);
  return p ? std::any(std::move(*p)) : std::any();
}

FrameReport HybridSystem::ProcessPrepared(const io::Frame& frame, const cv::Mat& depth,
                                          std::any prepared) {
  std::optional<sparse::PreparedFrame> sparse;
  if (auto* p = std::any_cast<sparse::PreparedFrame>(&prepared)) sparse = std::move(*p);
  const cv::Mat& image = frame.color.empty() ? frame.gray : frame.color;
  return Report(frame, slam_.Process(image, frame.gray, depth, frame.index, frame.timestamp,
                                     std::move(sparse)));
}

FrameReport HybridSystem::Process(const io::Frame& frame, const cv::Mat& depth) {
  return ProcessPrepared(frame, depth, {});
}

FrameReport HybridSystem::Report(const io::Frame& frame, const HybridFrameResult& r) {
  const dense::DenseFrameResult& d = r.dense;
  FrameReport rep;
  rep.status = SparseFrameStatus(r.sparse);
  if (rep.status == FrameStatus::kLost && d.tracked) rep.status = FrameStatus::kDenseOnly;
  status_[frame.index] = rep.status;
  ++sources_[PoseSourceName(r.pose_source)];
  ++reasons_[PoseReasonName(r.pose_reason)];
  const std::string state = sparse::TrackingStateName(r.sparse.state);
  ++states_[state];
  rep.T_world_cam = r.T_world_cam;
  rep.process_ms = r.ms_sparse + r.ms_loop + r.ms_dense;
  rep.warnings = r.sparse.warnings;
  t_sparse_.push_back(r.ms_sparse);
  t_dense_.push_back(r.ms_dense);
  t_total_.push_back(rep.process_ms);
  rep.columns = {state,
                 PoseSourceName(r.pose_source),
                 PoseReasonName(r.pose_reason),
                 d.tracked ? "1" : "0",
                 d.fused ? "1" : "0",
                 r.sparse.keyframe ? "1" : "0",
                 std::to_string(r.loops_applied),
                 Ms(r.ms_sparse),
                 Ms(r.ms_dense),
                 Ms(d.ms_tracking),
                 Ms(d.ms_prediction),
                 Ms(d.ms_fusion),
                 Ms(r.ms_loop),
                 std::to_string(d.surfels),
                 dense::TrackingFailureName(d.tracking.why),
                 std::to_string(d.tracking.constrained_directions),
                 fmt::format("{:.3g}", d.tracking.max_cov_diag),
                 fmt::format("{:.3g}", d.tracking.relative_information),
                 dense::LocalLoopOutcomeName(d.local_loop.outcome),
                 Ms(d.local_loop.ms),
                 fmt::format("{:.3f}", d.local_loop.inactive_coverage),
                 fmt::format("{:.3g}", d.local_loop.registration.max_cov_diag),
                 fmt::format("{:.4f}", d.local_loop.correction_m)};
  if (d.local_loop.outcome != dense::LocalLoopOutcome::kNotTried) {
    std::string key = dense::LocalLoopOutcomeName(d.local_loop.outcome);
    if (d.local_loop.outcome == dense::LocalLoopOutcome::kRegistrationFailed) {
      key += ": " + dense::TrackingFailureName(d.local_loop.registration.why);
    } else if (d.local_loop.outcome == dense::LocalLoopOutcome::kRejected) {
      key += ": " + d.local_loop.detail.substr(0, d.local_loop.detail.find(':'));
    }
    ++local_loops_[key];
  }
  return rep;
}

// Poses after every deformation (Results() holds them bent with the map).
void HybridSystem::SaveMap(const fs::path& dir) const {
  slam_.SaveMap(dir);
  SaveVocabulary(*vocabulary_.vocabulary, dir);
}

void HybridSystem::LoadMap(const fs::path& dir, bool localize) {
  slam_.LoadMap(dir, localize);
  spdlog::info("run: loaded {} keyframes, {} map points and {} surfels from {}{}",
               slam_.sparse().NumKeyFrames(), slam_.sparse().NumMapPoints(), slam_.map().size(),
               dir.string(), localize ? " (localisation only)" : "");
}

std::vector<FinalPose> HybridSystem::FinalTrajectory() const {
  std::vector<FinalPose> out;
  for (const HybridFrameResult& r : slam_.Results()) {
    const auto it = status_.find(r.index);
    const bool lost = it != status_.end() && it->second == FrameStatus::kLost;
    out.push_back({r.index, r.timestamp, r.T_world_cam, lost});
  }
  return out;
}

void HybridSystem::WriteOutputs(const fs::path& out, nlohmann::json* summary) const {
  const std::vector<FinalPose> sparse_poses = SparseFinal(slam_.sparse());
  io::WriteTumTrajectory(out / "sparse_trajectory.tum", TrackedTrajectory(sparse_poses));
  const io::PointCloud cloud = dense::StableSurfelCloud(slam_.map());
  const bool has_map = slam_.options().mode != HybridMode::kSparse;
  if (has_map) io::WritePly(out / "map.ply", cloud);  // mode sparse builds no map
  const std::vector<HybridFrameResult>& results = slam_.Results();
  if (has_map && render_.enabled && !results.empty()) {
    WriteRenders(slam_.map(), seq_.Camera(), results.front().T_world_cam,
                 results.back().T_world_cam, out);
  }
  const nlohmann::json loops = WriteHybridLoops(slam_.Loops(), out / "loops.csv");

  nlohmann::json& s = *summary;
  s["system"] = "hybrid";
  s["depth_weight"] = slam_.options().sparse.depth_weight;
  s["vocabulary"] = VocabularyJson(vocabulary_);
  s["mode"] = HybridModeName(slam_.options().mode);
  s["depth_noise"] = slam_.options().dense.fusion.noise.Describe();
  s["stable_confidence"] = slam_.options().dense.map.c_stable;
  s["depth_cutoff_m"] = slam_.options().dense.preprocess.max_depth;
  s["stable_tracking_coverage"] = slam_.options().dense.stable_tracking_coverage;
  s["early_refusal_cov_factor"] = slam_.options().dense.tracker.early_refusal_cov_factor;
  s["early_refusal_jump_factor"] = slam_.options().dense.tracker.early_refusal_jump_factor;
  s["pose_source"] = sources_;
  s["pose_reason"] = reasons_;
  s["sparse_states"] = states_;
  s["keyframes"] = slam_.sparse().NumKeyFrames();
  s["surfels"] = slam_.map().size();
  s["stable_surfels"] = cloud.size();
  s["loops"] = loops;
  s["local_loops"] = local_loops_;  // outcome per frame it was tried on
  if (slam_.SettledFrames() > 0) {
    s["final_poses"] = {
        {"frames", slam_.SettledFrames()},
        {"refinement",
         slam_.options().settled_refinement == SettledRefinement::kKeep ? "kept" : "dropped"}};
  }
  if (const auto& settle = slam_.FinalPosesDeformation()) {
    s["final_poses_deformation"] = {{"outcome", LoopOutcomeName(settle->outcome)},
                                    {"detail", settle->detail},
                                    {"constraints", settle->constraints},
                                    {"nodes", settle->nodes},
                                    {"mean_error_before_m", settle->mean_error_before_m},
                                    {"mean_error_after_m", settle->mean_error_after_m},
                                    {"ms", settle->ms}};
    spdlog::info("map onto the final keyframe poses: {} (mean error {:.3f} -> {:.3f} m) {}",
                 LoopOutcomeName(settle->outcome), settle->mean_error_before_m,
                 settle->mean_error_after_m, settle->detail);
  }
  s["median_ms"] = {{"sparse", io::Median(t_sparse_)},
                    {"dense", io::Median(t_dense_)},
                    {"total", io::Median(t_total_)}};
  const nlohmann::json ev = EvaluateAgainstGroundTruth(seq_, sparse_poses);
  if (ev.contains("ate_se3_rmse_m")) {
    s["sparse_ate_se3_rmse_m"] = ev["ate_se3_rmse_m"];
    spdlog::info("ATE (SE3) RMSE {:.4f} m (sparse alone)", ev["ate_se3_rmse_m"].get<double>());
  }
  spdlog::info("run: {} surfels ({} stable), {} loops", slam_.map().size(), cloud.size(),
               slam_.Loops().size());
}

}  // namespace hsdslam::pipeline
