// `hsdslam sparse SEQUENCE --out DIR [--depth SOURCE] [--frames N] [--vocab FILE]`: sparse
// ORB-SLAM3-style RGB-D tracking, local mapping and loop closing, with trajectories, keyframes,
// map points, loops, per-frame timing and a summary.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <string>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/depth_cli.h"
#include "apps/hsdslam/json_file.h"
#include "apps/hsdslam/progress.h"
#include "apps/hsdslam/sparse_cli.h"
#include "eval/trajectory_metrics.h"
#include "io/error.h"
#include "io/ply.h"
#include "io/sequence.h"
#include "io/trajectory.h"
#include "sparse/sparse_slam.h"

namespace hsdslam::app {

namespace {

struct SparseArgs {
  std::string sequence;
  std::string out;
  double th_depth = 40.0;
  double depth_edge = 0.0;
  double baseline = 0.0;  // 0: the sequence's own, else the virtual bf = 40
  bool free_running = false;
  bool no_loops = false;
  SparseCliOptions sparse;
  DepthCliOptions depth;
};

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

int RunSparse(const SparseArgs& args) {
  const auto t_start = std::chrono::steady_clock::now();
  const std::unique_ptr<io::Sequence> seq = io::OpenSequence(args.sequence);
  const size_t end = CheckedEndFrame(*seq, args.sparse);
  const std::unique_ptr<depth::DepthSource> depth_source = MakeDepthSourceFromCli(args.depth, *seq);
  const std::filesystem::path out = args.out;
  std::filesystem::create_directories(out);

  sparse::SparseSlamOptions options;
  const geometry::PinholeCamera camera = seq->Camera();
  options.th_depth = args.th_depth;
  options.depth_edge_threshold = args.depth_edge;
  ApplySparseCliOptions(args.sparse, camera, depth_source->Name(), &options);
  options.tracking.fps = seq->RateHz() > 0 ? seq->RateHz() : 30.0;
  options.deterministic = !args.free_running;
  options.loops.enabled = !args.no_loops;
  options.Check();

  // The vocabulary: the user's file, or trained on the first frames of this run.
  const VocabularyChoice vocab = LoadOrTrainVocabulary(args.sparse.vocab, *seq, args.sparse.first,
                                                       end, args.sparse.vocab_frames, options.orb);
  const std::shared_ptr<const sparse::Vocabulary>& vocabulary = vocab.vocabulary;
  const std::string& vocab_origin = vocab.origin;
  const double vocab_ms = vocab.ms;
  spdlog::info("vocabulary: {} words ({}), {:.0f} ms", vocabulary->NumWords(), vocab_origin,
               vocab_ms);

  sparse::SparseSlam slam(camera, args.baseline > 0 ? args.baseline : seq->Baseline(), vocabulary,
                          options);

  std::ofstream timing(out / "timing.csv");
  if (!timing) throw io::IoError(out / "timing.csv", "cannot write");
  timing << "frame,timestamp,state,method,inliers,features,keyframe,load_ms,"
            "depth_ms,extract_ms,"
            "track_ms,local_map_ms,keyframe_ms,mapping_ms,total_ms\n";
  std::map<std::string, size_t> state_counts;
  std::map<std::string, size_t> warning_counts;
  size_t unreadable = 0;
  double track_total_ms = 0;
  ProgressBar progress("sparse", end - args.sparse.first);
  for (size_t i = args.sparse.first; i < end; ++i) {
    std::optional<FrameWithDepth> loaded = LoadFrameWithDepth(*seq, *depth_source, i);
    if (!loaded) {  // the tracker just never sees it
      ++unreadable;
      progress.Update(i + 1 - args.sparse.first);
      continue;
    }
    const io::Frame& frame = loaded->frame;
    const double load_ms = loaded->load_ms, depth_ms = loaded->depth_ms;
    const sparse::FrameResult r = slam.ProcessFrame(frame.gray, loaded->depth, i, frame.timestamp);
    track_total_ms += r.total_ms;
    for (const auto& w : r.warnings) {
      // Repeated problems are reported a few times, then only counted.
      const std::string kind = w.substr(0, w.find(':'));
      if (++warning_counts[kind] <= 3) spdlog::warn("frame {}: {}", i, w);
    }
    const std::string state = sparse::TrackingStateName(r.state);
    ++state_counts[state];
    timing << fmt::format(
        "{},{:.6f},{},{},{},{},{},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:."
        "3f},"
        "{:.3f}\n",
        i, frame.timestamp, state, r.method.empty() ? "-" : r.method, r.inliers, r.num_features,
        r.keyframe ? 1 : 0, load_ms, depth_ms, r.extract_ms, r.track_ms, r.local_map_ms,
        r.keyframe_ms, r.mapping_ms, r.total_ms);
    progress.Update(i + 1 - args.sparse.first);
  }
  progress.Finish();
  slam.Finish();

  // Final trajectory: each frame through its reference keyframe's optimised pose.
  const auto traj = slam.Trajectory();
  io::Trajectory est;
  for (const auto& e : traj) {
    est.stamps.push_back(e.timestamp);
    est.poses.push_back(e.T_world_cam);
  }
  io::WriteTumTrajectory(out / "trajectory.tum", est);
  io::WriteKittiTrajectory(out / "trajectory.kitti", est);
  io::Trajectory kfs;
  for (const auto& k : slam.KeyFramePoses()) {
    kfs.stamps.push_back(k.timestamp);
    kfs.poses.push_back(k.T_world_cam);
  }
  io::WriteTumTrajectory(out / "keyframes.tum", kfs);
  io::PointCloud cloud;
  for (const auto& p : slam.MapPointPositions()) cloud.points.push_back(p.cast<float>());
  io::WritePly(out / "map_points.ply", cloud);
  const std::vector<sparse::LoopRecord> loops = slam.Loops();
  {
    std::ofstream f(out / "loops.csv");
    if (!f) throw io::IoError(out / "loops.csv", "cannot write");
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
    if (!f) throw io::IoError(out / "loops.csv", "write failed");
  }

  nlohmann::json summary;
  summary["sequence"] = seq->Root().string();
  summary["format"] = seq->Format();
  summary["frames"] = end - args.sparse.first;
  summary["first_frame"] = args.sparse.first;
  summary["frames_with_pose"] = traj.size();
  summary["frames_unreadable"] = unreadable;
  summary["depth_source"] = depth_source->Name();
  summary["deterministic"] = !args.free_running;
  summary["features"] = options.orb.num_features;
  summary["depth_weight"] = options.depth_weight;
  summary["vocabulary"] = {
      {"origin", vocab_origin}, {"words", vocabulary->NumWords()}, {"build_ms", vocab_ms}};
  summary["states"] = state_counts;
  summary["warnings"] = warning_counts;
  summary["keyframes"] = slam.NumKeyFrames();
  summary["map_points"] = slam.NumMapPoints();
  const sparse::LocalMappingStats ms = slam.MappingStats();
  summary["local_mapping"] = {{"keyframes_processed", ms.keyframes_processed},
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
  summary["ba_lag_frames"] = options.ba_lag_frames;
  const sparse::LoopClosingStats ls = slam.LoopStats();
  nlohmann::json loop_list = nlohmann::json::array();
  for (const auto& l : loops) {
    loop_list.push_back({{"frame", l.frame_index},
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
  summary["loop_closing"] = {
      {"enabled", !args.no_loops},
      {"loops", ls.loops},
      {"keyframes_queried", ls.keyframes_queried},
      {"candidates_verified", ls.candidates_verified},
      {"candidates_rejected", ls.candidates_rejected},
      {"rejected_implausible", ls.rejected_implausible},
      {"detect_ms_mean",
       ls.keyframes_queried > 0 ? ls.detect_ms_total / ls.keyframes_queried : 0.0},
      {"global_ba_runs", ls.global_ba_runs},
      {"global_ba_merged", ls.global_ba_merged},
      {"global_ba_aborted", ls.global_ba_aborted},
      {"accepted", loop_list}};
  const size_t processed = end - args.sparse.first - unreadable;
  summary["tracking_fps"] = track_total_ms > 0 ? 1000.0 * processed / track_total_ms : 0.0;
  summary["wall_s"] = MsSince(t_start) / 1000.0;

  // ATE against the sequence's ground truth, when it has one (SE3 alignment).
  std::vector<size_t> frames;
  std::vector<double> stamps;
  std::vector<geometry::SE3> poses;
  for (const auto& e : traj) {
    frames.push_back(e.index);
    stamps.push_back(e.timestamp);
    poses.push_back(e.T_world_cam);
  }
  if (const auto ate = AteAgainstGroundTruth(*seq, frames, stamps, poses)) {
    summary["ate_se3_rmse_m"] = ate->stats.rmse;
    summary["ate_pairs"] = ate->stats.count;
    spdlog::info("ATE (SE3) RMSE {:.4f} m over {} frames", ate->stats.rmse, ate->stats.count);
  }
  WriteJsonFile(out / "summary.json", summary);
  spdlog::info(
      "sparse: {} frames, {} with a pose, {} keyframes, {} map "
      "points, {:.1f} frames/s",
      end - args.sparse.first, traj.size(), slam.NumKeyFrames(), slam.NumMapPoints(),
      summary["tracking_fps"].get<double>());
  return 0;
}

}  // namespace

void AddSparseCommand(CLI::App& app) {
  auto args = std::make_shared<SparseArgs>();
  args->depth.source = "sensor";
  CLI::App* sub = app.add_subcommand("sparse",
                                     "Sparse RGB-D tracking and local mapping "
                                     "(ORB-SLAM3 style) on a sequence");
  sub->add_option("sequence", args->sequence, "Dataset folder (KITTI, TUM RGB-D, 7-Scenes, ...)")
      ->required();
  sub->add_option("--out", args->out, "Output folder")->required();
  AddSparseCliOptions(*sub, args->sparse);
  sub->add_option("--depth-edge", args->depth_edge,
                  "Drop keypoint depth where inverse depth around it is not locally planar by "
                  "more than this fraction (silhouettes, holes; 0 keeps all)")
      ->capture_default_str();
  sub->add_option("--th-depth", args->th_depth,
                  "Close/far split as a multiple of the baseline (ORB-SLAM ThDepth)")
      ->capture_default_str();
  sub->add_option("--baseline", args->baseline,
                  "Baseline in metres for uR = u - b*fx/d (0: the sequence's, else 40 / fx)")
      ->capture_default_str();
  sub->add_flag("--free-running", args->free_running,
                "Let tracking and local mapping race as in ORB-SLAM (a little faster, but the "
                "output changes from run to run); by default tracking waits for local mapping");
  sub->add_flag("--no-loops", args->no_loops,
                "Disable loop closing (on by default: place recognition, loop correction, "
                "essential graph and global BA)");
  AddDepthOptions(*sub, args->depth);
  sub->footer(
      "Writes trajectory.tum, trajectory.kitti, keyframes.tum, "
      "map_points.ply, timing.csv, loops.csv and\n"
      "summary.json to --out.\n\n"
      "Example:\n"
      "  hsdslam sparse ../shared/data/7scenes --depth sensor --frames "
      "300 --out runs/7s");
  sub->callback([args] { RunCommand([args] { return RunSparse(*args); }); });
}

}  // namespace hsdslam::app
