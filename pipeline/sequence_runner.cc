#include "pipeline/sequence_runner.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <future>
#include <limits>
#include <map>
#include <stdexcept>

#include "eval/trajectory_metrics.h"
#include "io/error.h"
#include "io/timing.h"
#include "io/trajectory.h"

namespace hsdslam::pipeline {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

std::string_view FrameStatusName(FrameStatus s) {
  switch (s) {
    case FrameStatus::kTracked:
      return "tracked";
    case FrameStatus::kRelocalised:
      return "relocalised";
    case FrameStatus::kLost:
      return "lost";
    case FrameStatus::kSkipped:
      return "skipped";
    case FrameStatus::kDenseOnly:
      return "dense-only";
  }
  return "lost";
}

void SequenceRunnerOptions::Check() const {
  if (out.empty()) throw std::invalid_argument("SequenceRunnerOptions: out must be set");
  if (localize && load_map.empty()) throw std::invalid_argument("--localize needs --load-map DIR");
  if (!load_map.empty() && !fs::is_directory(load_map)) {
    throw io::IoError(load_map, "--load-map: no such folder");
  }
}

std::any SlamSystem::Prepare(const io::Frame& /*frame*/, const cv::Mat& /*depth*/) const {
  return {};
}

FrameReport SlamSystem::ProcessPrepared(const io::Frame& frame, const cv::Mat& depth,
                                        std::any /*prepared*/) {
  return Process(frame, depth);
}

void SlamSystem::SaveMap(const fs::path& /*dir*/) const {
  throw std::invalid_argument("this system cannot save its map");
}

void SlamSystem::LoadMap(const fs::path& /*dir*/, bool /*localize*/) {
  throw std::invalid_argument("this system cannot load a map");
}

size_t CheckedEndFrame(const io::Sequence& seq, size_t first, size_t frames) {
  if (seq.NumFrames() == 0) throw io::IoError(seq.Root(), "the sequence has no frames");
  if (first >= seq.NumFrames()) {
    throw std::invalid_argument(
        fmt::format("--first {} is past the last frame ({})", first, seq.NumFrames() - 1));
  }
  return frames == 0 ? seq.NumFrames() : std::min(seq.NumFrames(), first + frames);
}

cv::Mat SanitiseDepth(const cv::Mat& depth, const cv::Size& image_size,
                      std::vector<std::string>* warnings) {
  if (depth.empty()) return depth;
  if (depth.type() != CV_32FC1 || depth.size() != image_size) {
    warnings->push_back(
        fmt::format("depth: {}x{} (type {}) does not match the {}x{} image; ignored", depth.cols,
                    depth.rows, depth.type(), image_size.width, image_size.height));
    return {};
  }
  if (cv::checkRange(depth, true, nullptr, 0.0, std::numeric_limits<double>::max())) return depth;
  // NaN, inf or negative values: no depth there.
  cv::Mat clean = depth.clone();
  size_t bad = 0;
  for (int r = 0; r < clean.rows; ++r) {
    float* row = clean.ptr<float>(r);
    for (int c = 0; c < clean.cols; ++c) {
      if (std::isfinite(row[c]) && row[c] >= 0) continue;
      row[c] = 0;
      ++bad;
    }
  }
  warnings->push_back(fmt::format("depth: {} non-finite or negative values set to 0", bad));
  return clean;
}

nlohmann::json EvaluateAgainstGroundTruth(const io::Sequence& seq,
                                          const std::vector<FinalPose>& poses) {
  eval::AssociatedPoses pairs;
  for (const FinalPose& p : poses) {
    if (p.lost) continue;
    if (auto gt = seq.GroundTruth(p.index)) {
      pairs.est_index.push_back(pairs.est.size());
      pairs.gt.push_back(*gt);
      pairs.est.push_back(p.T_world_cam);
      pairs.stamps.push_back(p.timestamp);
      pairs.gt_index.push_back(p.index);
    }
  }
  nlohmann::json j = nlohmann::json::object();
  if (pairs.size() < 3) return j;
  const eval::AteResult ate = eval::ComputeAte(pairs, eval::Alignment::kSE3);
  j["ate_se3_rmse_m"] = ate.stats.rmse;
  j["ate_pairs"] = ate.stats.count;
  const eval::TrajectoryEvalOptions defaults;
  const eval::KittiResult kitti =
      eval::ComputeKittiRelative(pairs, defaults.kitti_step, defaults.kitti_lengths_m);
  if (kitti.t_rel_percent) {
    j["t_rel_percent"] = *kitti.t_rel_percent;
    j["r_rel_deg_per_100m"] = kitti.r_rel_deg_per_100m.value_or(0.0);
  } else {
    j["t_rel_note"] = kitti.note;
  }
  return j;
}

io::Trajectory TrackedTrajectory(const std::vector<FinalPose>& poses) {
  io::Trajectory tum;
  for (const FinalPose& p : poses) {
    if (p.lost) continue;
    tum.stamps.push_back(p.timestamp);
    tum.poses.push_back(p.T_world_cam);
  }
  return tum;
}

namespace {

std::ofstream OpenOutput(const fs::path& file) {
  std::ofstream f(file);
  if (!f) throw io::IoError(file, "cannot write");
  return f;
}

void WriteSummary(const fs::path& file, const nlohmann::json& j) {
  std::ofstream f = OpenOutput(file);
  f << j.dump(2) << "\n";
  f.close();
  if (!f) throw io::IoError(file, "write failed");
}

// The per-frame bookkeeping of one run.
struct RunLog {
  std::map<std::string, size_t> status_counts;
  std::map<std::string, size_t> warning_counts;
  std::vector<double> latency_ms;
  std::vector<size_t> latency_frame;
  size_t processed = 0;
};

void CountWarnings(size_t index, const std::vector<std::string>& warnings, RunLog* log) {
  for (const std::string& w : warnings) {
    // Repeated problems are reported a few times, then only counted.
    const std::string kind = w.substr(0, w.find(':'));
    if (++log->warning_counts[kind] <= 3) spdlog::warn("frame {}: {}", index, w);
  }
}

// KITTI files have one line per frame and no timestamps, so every frame of the range gets one:
// its final pose, including the pose a system carried through a lost frame; a frame with no pose
// at all (skipped, before initialisation) repeats the previous line (identity before the first).
io::Trajectory KittiLines(const std::vector<FinalPose>& poses, size_t first, size_t end) {
  std::map<size_t, geometry::SE3> by_frame;
  for (const FinalPose& p : poses) by_frame[p.index] = p.T_world_cam;
  io::Trajectory t;
  geometry::SE3 last;
  for (size_t i = first; i < end; ++i) {
    if (auto it = by_frame.find(i); it != by_frame.end()) last = it->second;
    t.stamps.push_back(static_cast<double>(i));
    t.poses.push_back(last);
  }
  return t;
}

nlohmann::json LatencySummary(const RunLog& log) {
  nlohmann::json j;
  j["median_ms"] = io::Median(log.latency_ms);
  j["p99_ms"] = io::Percentile(log.latency_ms, 99.0);
  if (!log.latency_ms.empty()) {
    const auto it = std::max_element(log.latency_ms.begin(), log.latency_ms.end());
    j["max_ms"] = *it;
    j["max_frame"] = log.latency_frame[static_cast<size_t>(it - log.latency_ms.begin())];
  }
  return j;
}

// Frame i and its usable depth. An unreadable frame is none, unusable depth empty: neither ends
// a run.
struct Inputs {
  std::optional<io::Frame> frame;
  cv::Mat depth;
  double load_ms = 0, depth_ms = 0;
  std::vector<std::string> warnings;
  std::any prepared;  // SlamSystem::Prepare's result
};

Inputs LoadInputs(const io::Sequence& seq, depth::DepthSource& source, const SlamSystem& system,
                  size_t i) {
  Inputs in;
  std::vector<std::string>* warnings = &in.warnings;
  auto t0 = Clock::now();
  try {
    in.frame = seq.LoadFrame(i, source.Needs());  // decode only what the depth source reads
  } catch (const std::exception& e) {             // io::IoError, or a decoder's cv::Exception
    warnings->push_back(fmt::format("unreadable: {} (skipped)", e.what()));
  }
  in.load_ms = io::MsSince(t0);
  if (!in.frame) return in;
  t0 = Clock::now();
  try {
    depth::DepthMap dm = source.ComputeFrame(seq, *in.frame);
    if (dm.valid) in.depth = dm.depth;
    warnings->insert(warnings->end(), dm.warnings.begin(), dm.warnings.end());
  } catch (const std::exception& e) {  // an unreadable depth file or LiDAR scan: no depth
    warnings->push_back(fmt::format("depth: {} (frame processed without depth)", e.what()));
  }
  in.depth = SanitiseDepth(in.depth, in.frame->gray.size(), warnings);
  in.depth_ms = io::MsSince(t0);
  try {
    in.prepared = system.Prepare(*in.frame, in.depth);
  } catch (const std::exception&) {  // left to Process, which meets the same error and reports it
  }
  return in;
}

// Loads the frames of a range one ahead of the system on a second thread, so that decoding
// and depth overlap processing (or its waits for the back end). One load at a time, in frame
// order: the depth source sees the same calls in the same order as without it.
class Prefetcher {
 public:
  Prefetcher(const io::Sequence& seq, depth::DepthSource& source, const SlamSystem& system,
             size_t end, bool ahead)
      : seq_(seq), source_(source), system_(system), end_(end), ahead_(ahead) {}
  ~Prefetcher() {
    if (pending_.valid()) pending_.wait();  // the source outlives no load of ours
  }
  Prefetcher(const Prefetcher&) = delete;
  Prefetcher& operator=(const Prefetcher&) = delete;

  // The inputs of frame `i`, which must be the next frame of the range.
  Inputs Take(size_t i) {
    Inputs in = pending_.valid() ? pending_.get() : LoadInputs(seq_, source_, system_, i);
    if (ahead_ && i + 1 < end_) {
      pending_ = std::async(std::launch::async, LoadInputs, std::cref(seq_), std::ref(source_),
                            std::cref(system_), i + 1);
    }
    return in;
  }

 private:
  const io::Sequence& seq_;
  depth::DepthSource& source_;
  const SlamSystem& system_;
  size_t end_;
  bool ahead_;
  std::future<Inputs> pending_;
};

// Runs frame i through the system; writes its frames.csv row and its online pose, both flushed.
void ProcessFrame(Inputs in, SlamSystem& system, size_t i, const io::Sequence& seq, RunLog* log,
                  std::ofstream& frames_csv, std::ofstream& online) {
  ++log->processed;
  std::vector<std::string> warnings = std::move(in.warnings);
  FrameReport report;
  report.status = FrameStatus::kSkipped;
  if (in.frame) {
    report = in.prepared.has_value()
                 ? system.ProcessPrepared(*in.frame, in.depth, std::move(in.prepared))
                 : system.Process(*in.frame, in.depth);
    warnings.insert(warnings.end(), report.warnings.begin(), report.warnings.end());
  }
  CountWarnings(i, warnings, log);
  const std::string status(FrameStatusName(report.status));
  ++log->status_counts[status];
  const double total = in.load_ms + in.depth_ms + report.process_ms;
  if (in.frame) {
    log->latency_ms.push_back(total);
    log->latency_frame.push_back(i);
  }
  const double stamp = in.frame ? in.frame->timestamp : seq.Timestamp(i);
  frames_csv << fmt::format("{},{:.6f},{},{:.3f},{:.3f},{:.3f},{:.3f}", i, stamp, status,
                            in.load_ms, in.depth_ms, report.process_ms, total);
  for (const std::string& c : report.columns) frames_csv << ',' << c;
  frames_csv << std::endl;  // flushed: a crash keeps every finished frame
  const bool trusted =
      report.status != FrameStatus::kLost && report.status != FrameStatus::kSkipped;
  if (report.T_world_cam && trusted)
    online << io::TumLine(stamp, *report.T_world_cam) << std::flush;
}

// The frame loop over [first, end); false when `stop` ended it early.
bool RunFrames(const io::Sequence& seq, depth::DepthSource& source, SlamSystem& system,
               const SequenceRunnerOptions& options, size_t end, const std::atomic<bool>* stop,
               RunLog* log) {
  const auto t_start = Clock::now();
  std::ofstream frames_csv = OpenOutput(options.out / "frames.csv");
  frames_csv << "frame,timestamp,status,load_ms,depth_ms,process_ms,total_ms";
  for (const std::string& c : system.Columns()) frames_csv << ',' << c;
  frames_csv << '\n';
  std::ofstream online = OpenOutput(options.out / "trajectory_online.tum");
  const size_t n = end - options.first;
  int last_decile = 0;
  Prefetcher loader(seq, source, system, end, options.prefetch);
  for (size_t i = options.first; i < end; ++i) {
    if (stop != nullptr && stop->load()) return false;
    ProcessFrame(loader.Take(i), system, i, seq, log, frames_csv, online);
    const size_t done = i + 1 - options.first;
    if (options.refresh_every > 0 && done % options.refresh_every == 0 && options.on_refresh) {
      options.on_refresh(done);
    }
    const int decile = static_cast<int>(10 * done / n);
    if (options.progress && decile > last_decile) {
      last_decile = decile;
      spdlog::info("{}%: {}/{} frames, {:.1f} s", 10 * decile, done, n,
                   io::MsSince(t_start) / 1000.0);
    }
  }
  return true;
}

// trajectory.tum (lost frames left out, as ORB-SLAM3 writes it) and trajectory.kitti; returns the
// number of poses in the TUM file.
size_t WriteTrajectories(const std::vector<FinalPose>& poses, const fs::path& out, size_t first,
                         size_t processed) {
  const io::Trajectory tum = TrackedTrajectory(poses);
  io::WriteTumTrajectory(out / "trajectory.tum", tum);
  io::WriteKittiTrajectory(out / "trajectory.kitti", KittiLines(poses, first, first + processed));
  return tum.size();
}

size_t StatusCount(const RunLog& log, FrameStatus s) {
  const auto it = log.status_counts.find(std::string(FrameStatusName(s)));
  return it == log.status_counts.end() ? 0 : it->second;
}

}  // namespace

SequenceRunner::SequenceRunner(const io::Sequence& seq, depth::DepthSource& depth,
                               SequenceRunnerOptions options)
    : seq_(seq), depth_(depth), options_(std::move(options)) {
  options_.Check();
}

nlohmann::json SequenceRunner::Run(SlamSystem& system, const std::atomic<bool>* stop) {
  const auto t_start = Clock::now();
  const size_t end = CheckedEndFrame(seq_, options_.first, options_.frames);
  fs::create_directories(options_.out);
  if (!options_.load_map.empty()) system.LoadMap(options_.load_map, options_.localize);
  RunLog log;
  const bool interrupted = !RunFrames(seq_, depth_, system, options_, end, stop, &log);
  if (interrupted) spdlog::warn("interrupted: writing the outputs of the frames done so far");
  system.Finish();
  const std::vector<FinalPose> poses = system.FinalTrajectory();

  nlohmann::json summary;
  summary["sequence"] = seq_.Root().string();
  summary["format"] = seq_.Format();
  summary["first_frame"] = options_.first;
  summary["frames"] = end - options_.first;
  summary["frames_processed"] = log.processed;
  summary["interrupted"] = interrupted;
  summary["depth_source"] = depth_.Name();
  summary["frame_status"] = log.status_counts;
  summary["frames_lost"] = StatusCount(log, FrameStatus::kLost);
  summary["frames_skipped"] = StatusCount(log, FrameStatus::kSkipped);
  summary["frames_with_pose"] =
      WriteTrajectories(poses, options_.out, options_.first, log.processed);
  summary["warnings"] = log.warning_counts;
  summary["latency"] = LatencySummary(log);
  system.WriteOutputs(options_.out, &summary);
  summary.update(EvaluateAgainstGroundTruth(seq_, poses));
  if (!options_.load_map.empty()) {
    summary["map_loaded"] = options_.load_map.string();
    summary["localize"] = options_.localize;
  }
  if (!options_.save_map.empty()) {
    fs::create_directories(options_.save_map);
    system.SaveMap(options_.save_map);
    summary["map_saved"] = options_.save_map.string();
  }
  summary["wall_s"] = io::MsSince(t_start) / 1000.0;
  WriteSummary(options_.out / "summary.json", summary);
  if (summary.contains("ate_se3_rmse_m")) {
    spdlog::info("ATE (SE3) RMSE {:.4f} m over {} frames", summary["ate_se3_rmse_m"].get<double>(),
                 summary["ate_pairs"].get<size_t>());
  }
  return summary;
}

}  // namespace hsdslam::pipeline
