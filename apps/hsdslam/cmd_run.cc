// `hsdslam run SEQUENCE --out DIR [--depth SOURCE]`: the hybrid system. The sparse tracker's pose
// starts the dense frame-to-model alignment, the refined pose fuses the frame into the surfel
// map, and sparse loop closures bend the map through a deformation graph.
#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/depth_cli.h"
#include "apps/hsdslam/json_file.h"
#include "apps/hsdslam/progress.h"
#include "apps/hsdslam/sparse_cli.h"
#include "dense/render.h"
#include "dense/surfel_export.h"
#include "io/error.h"
#include "io/ply.h"
#include "io/sequence.h"
#include "io/trajectory.h"
#include "pipeline/hybrid_slam.h"

namespace hsdslam::app {

namespace {

namespace fs = std::filesystem;

struct RunArgs {
  std::string sequence;
  std::string out;
  float max_depth = dense::DenseSlamOptions{}.prediction_max_depth;
  float icp_max_rms = dense::TrackerOptions{}.max_icp_rms_sigma;
  std::string mode = pipeline::HybridModeName(pipeline::HybridSlamOptions{}.mode);
  float c_stable = 0.0f;  // 0: the depth source's default (dense::DefaultStableConfidence)
  float w_rgb = 0.0f;     // ICP only by default (see TrackerOptions::w_rgb)
  int node_every = pipeline::LoopDeformationOptions().node_every_n_surfels;
  bool no_loops = false;
  bool no_deform = false;
  bool no_render = false;
  SparseCliOptions sparse;
  DepthCliOptions depth;
};

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

int RunHybrid(const RunArgs& args) {
  const auto t_start = std::chrono::steady_clock::now();
  const std::unique_ptr<io::Sequence> seq = io::OpenSequence(args.sequence);
  const size_t end = CheckedEndFrame(*seq, args.sparse);
  const std::unique_ptr<depth::DepthSource> depth_source = MakeDepthSourceFromCli(args.depth, *seq);
  const fs::path out = args.out;
  fs::create_directories(out);

  const geometry::PinholeCamera camera = seq->Camera();
  pipeline::HybridSlamOptions options;
  const std::optional<pipeline::HybridMode> mode = pipeline::ParseHybridMode(args.mode);
  if (!mode) throw std::invalid_argument("--mode must be O, H, H+L, dense or sparse");
  options.mode = *mode;
  ApplySparseCliOptions(args.sparse, camera, depth_source->Name(), &options.sparse);
  options.sparse.tracking.fps = seq->RateHz() > 0 ? seq->RateHz() : 30.0;
  options.sparse.loops.enabled = !args.no_loops;
  // The dense side as `hsdslam dense` runs it (ICP only: colour is not registered to depth on
  // every dataset; see TrackerOptions::w_rgb).
  options.dense.tracker.w_rgb = args.w_rgb;
  options.dense.preprocess.max_depth = args.max_depth;
  options.dense.prediction_max_depth = args.max_depth;
  dense::ApplyDepthNoise(depth_source->Noise(*seq), &options.dense);
  if (args.c_stable > 0.0f) options.dense.map.c_stable = args.c_stable;
  options.dense.tracker.max_icp_rms_sigma = args.icp_max_rms;
  options.deform_on_loops = !args.no_deform;
  options.deformation.node_every_n_surfels = args.node_every;
  options.Check();

  const VocabularyChoice vocab =
      LoadOrTrainVocabulary(args.sparse.vocab, *seq, args.sparse.first, end,
                            args.sparse.vocab_frames, options.sparse.orb);
  spdlog::info("vocabulary: {} words ({}), {:.0f} ms", vocab.vocabulary->NumWords(), vocab.origin,
               vocab.ms);
  pipeline::HybridSlam slam(camera, seq->Baseline(), vocab.vocabulary, options);

  std::ofstream timing(out / "timing.csv");
  if (!timing) throw io::IoError(out / "timing.csv", "cannot write");
  timing << "frame,timestamp,sparse_state,pose_source,pose_reason,dense_tracked,fused,keyframe,"
            "loops,load_ms,"
            "depth_ms,sparse_ms,dense_ms,dense_tracking_ms,dense_prediction_ms,dense_fusion_ms,"
            "loop_ms,total_ms,surfels,dense_failure\n";
  std::map<std::string, size_t> sources, reasons, states;
  std::vector<double> t_total, t_sparse, t_dense, t_depth;
  size_t unreadable = 0;
  ProgressBar progress("run", end - args.sparse.first);
  for (size_t i = args.sparse.first; i < end; ++i) {
    std::optional<FrameWithDepth> loaded = LoadFrameWithDepth(*seq, *depth_source, i);
    if (!loaded) {
      ++unreadable;
      progress.Update(i + 1 - args.sparse.first);
      continue;
    }
    const io::Frame& frame = loaded->frame;
    const double load_ms = loaded->load_ms, depth_ms = loaded->depth_ms;
    const cv::Mat& image = frame.color.empty() ? frame.gray : frame.color;
    const pipeline::HybridFrameResult r =
        slam.Process(image, frame.gray, loaded->depth, i, frame.timestamp);
    ++sources[pipeline::PoseSourceName(r.pose_source)];
    ++reasons[pipeline::PoseReasonName(r.pose_reason)];
    ++states[sparse::TrackingStateName(r.sparse.state)];
    const dense::DenseFrameResult& d = r.dense;
    const double total = load_ms + depth_ms + r.ms_sparse + r.ms_loop + r.ms_dense;
    t_total.push_back(total);
    t_sparse.push_back(r.ms_sparse);
    t_dense.push_back(r.ms_dense);
    t_depth.push_back(depth_ms);
    timing << fmt::format(
        "{},{:.6f},{},{},{},{},{},{},{},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},{:.3f},"
        "{:.3f},{},{}\n",
        i, frame.timestamp, sparse::TrackingStateName(r.sparse.state),
        pipeline::PoseSourceName(r.pose_source), pipeline::PoseReasonName(r.pose_reason),
        d.tracked ? 1 : 0, d.fused ? 1 : 0, r.sparse.keyframe ? 1 : 0, r.loops_applied, load_ms,
        depth_ms, r.ms_sparse, r.ms_dense, d.ms_tracking, d.ms_prediction, d.ms_fusion, r.ms_loop,
        total, d.surfels, dense::TrackingFailureName(d.tracking.why));
    progress.Update(i + 1 - args.sparse.first);
  }
  progress.Finish();
  slam.Finish();

  // Poses after every deformation (Results() holds them bent with the map).
  io::Trajectory est;
  std::vector<size_t> frames;
  for (const pipeline::HybridFrameResult& r : slam.Results()) {
    est.stamps.push_back(r.timestamp);
    est.poses.push_back(r.T_world_cam);
    frames.push_back(r.index);
  }
  io::WriteTumTrajectory(out / "trajectory.tum", est);
  io::WriteKittiTrajectory(out / "trajectory.kitti", est);
  io::Trajectory sparse_traj;
  std::vector<size_t> sparse_frames;
  for (const auto& e : slam.sparse().Trajectory()) {
    sparse_traj.stamps.push_back(e.timestamp);
    sparse_traj.poses.push_back(e.T_world_cam);
    sparse_frames.push_back(e.index);
  }
  io::WriteTumTrajectory(out / "sparse_trajectory.tum", sparse_traj);
  const io::PointCloud cloud = dense::StableSurfelCloud(slam.map());
  if (options.mode != pipeline::HybridMode::kSparse) io::WritePly(out / "map.ply", cloud);
  if (!args.no_render && !est.poses.empty()) {
    dense::WritePng(out / "render_final.png",
                    dense::RenderView(slam.map(), camera, est.poses.back(), {}));
    const Eigen::Vector3d up = est.poses.front().RotationMatrix() * Eigen::Vector3d(0, -1, 0);
    const dense::BirdseyeView top = dense::RenderBirdseye(slam.map(), up, {});
    if (!top.image.empty()) dense::WritePng(out / "render_birdseye.png", top.image);
  }
  {
    std::ofstream f(out / "loops.csv");
    if (!f) throw io::IoError(out / "loops.csv", "cannot write");
    f << "frame,loop_keyframe_frame,matched_frame,stage,deformed,constraints,nodes,"
         "mean_error_before_m,mean_error_after_m,ms,outcome\n";
    for (const pipeline::HybridLoopRecord& l : slam.Loops()) {
      std::string why = l.outcome;
      std::replace(why.begin(), why.end(), ',', ';');
      f << fmt::format("{},{},{},{},{},{},{},{:.4f},{:.4f},{:.1f},{}\n", l.frame_index,
                       l.loop_keyframe_frame, l.matched_frame, l.stage, l.deformed ? 1 : 0,
                       l.constraints, l.nodes, l.mean_error_before_m, l.mean_error_after_m, l.ms,
                       why);
      spdlog::info("loop ({}) at frame {}: keyframe of frame {} -> frame {}: {}", l.stage,
                   l.frame_index, l.loop_keyframe_frame, l.matched_frame, l.outcome);
    }
    if (!f) throw io::IoError(out / "loops.csv", "write failed");
  }

  nlohmann::json summary;
  summary["sequence"] = seq->Root().string();
  summary["format"] = seq->Format();
  summary["frames"] = end - args.sparse.first;
  summary["first_frame"] = args.sparse.first;
  summary["frames_unreadable"] = unreadable;
  summary["frames_with_pose"] = est.poses.size();
  summary["depth_source"] = depth_source->Name();
  summary["depth_weight"] = options.sparse.depth_weight;
  summary["vocabulary"] = {
      {"origin", vocab.origin}, {"words", vocab.vocabulary->NumWords()}, {"build_ms", vocab.ms}};
  summary["mode"] = pipeline::HybridModeName(options.mode);
  summary["depth_noise"] = options.dense.fusion.noise.Describe();
  summary["stable_confidence"] = options.dense.map.c_stable;
  summary["pose_source"] = sources;
  summary["pose_reason"] = reasons;
  summary["sparse_states"] = states;
  summary["keyframes"] = slam.sparse().NumKeyFrames();
  summary["surfels"] = slam.map().size();
  summary["stable_surfels"] = cloud.size();
  nlohmann::json loops = nlohmann::json::array();
  for (const pipeline::HybridLoopRecord& l : slam.Loops()) {
    loops.push_back({{"frame", l.frame_index},
                     {"loop_keyframe_frame", l.loop_keyframe_frame},
                     {"matched_frame", l.matched_frame},
                     {"stage", l.stage},
                     {"deformed", l.deformed},
                     {"constraints", l.constraints},
                     {"nodes", l.nodes},
                     {"mean_error_before_m", l.mean_error_before_m},
                     {"mean_error_after_m", l.mean_error_after_m},
                     {"ms", l.ms},
                     {"outcome", l.outcome}});
  }
  summary["loops"] = loops;
  summary["median_ms"] = {{"depth", Median(t_depth)},
                          {"sparse", Median(t_sparse)},
                          {"dense", Median(t_dense)},
                          {"total", Median(t_total)}};
  summary["wall_s"] = MsSince(t_start) / 1000.0;
  if (const auto ate = AteAgainstGroundTruth(*seq, frames, est.stamps, est.poses)) {
    summary["ate_se3_rmse_m"] = ate->stats.rmse;
    summary["ate_pairs"] = ate->stats.count;
    spdlog::info("ATE (SE3) RMSE {:.4f} m over {} frames (hybrid)", ate->stats.rmse,
                 ate->stats.count);
  }
  if (const auto ate =
          AteAgainstGroundTruth(*seq, sparse_frames, sparse_traj.stamps, sparse_traj.poses)) {
    summary["sparse_ate_se3_rmse_m"] = ate->stats.rmse;
    spdlog::info("ATE (SE3) RMSE {:.4f} m (sparse alone)", ate->stats.rmse);
  }
  WriteJsonFile(out / "summary.json", summary);
  spdlog::info("run: {} frames, {} surfels ({} stable), {} loops, median {:.1f} ms/frame -> {}",
               est.poses.size(), slam.map().size(), cloud.size(), slam.Loops().size(),
               Median(t_total), out.string());
  return 0;
}

}  // namespace

void AddRunCommand(CLI::App& app) {
  auto args = std::make_shared<RunArgs>();
  args->depth.source = "sensor";
  auto* sub = app.add_subcommand(
      "run",
      "The hybrid system: sparse tracking -> dense refinement -> surfel fusion, sparse loops bend "
      "the map");
  sub->add_option("SEQUENCE", args->sequence, "Sequence folder (KITTI, 7-Scenes, TUM RGB-D, ...)")
      ->required();
  sub->add_option("--out", args->out, "Output folder")->required();
  AddDepthOptions(*sub, args->depth);
  AddSparseCliOptions(*sub, args->sparse);
  sub->add_option("--depth-cutoff", args->max_depth, "Fuse and track only depth up to this (m)")
      ->capture_default_str();
  sub->add_option("--mode", args->mode,
                  "O (fuse at the sparse poses), H (dense refinement, loops do not bend the map), "
                  "H+L (the full system), dense (ElasticFusion alone), sparse (no map); "
                  "--no-deform makes H+L behave as H")
      ->capture_default_str();
  sub->add_option("--w-rgb", args->w_rgb,
                  "Weight of the photometric term of the dense alignment (the paper's 0.1; only "
                  "where colour is registered to depth, e.g. KITTI and rendered drives)")
      ->capture_default_str();
  sub->add_option("--stable-confidence", args->c_stable,
                  "Confidence at which a surfel is stable (0 = the depth source's default: 10 "
                  "for sensor/LiDAR/gt, lower for network/predicted/stereo)")
      ->capture_default_str();
  sub->add_option("--icp-max-rms", args->icp_max_rms,
                  "Dense alignment fails above this RMS of the ICP residuals, in standard "
                  "deviations of the depth source's noise (--depth-sigma for network depth)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--node-every", args->node_every,
                  "Deformation graph: one node per this many surfels (in time order)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_flag("--no-loops", args->no_loops, "No sparse loop closing");
  sub->add_flag("--no-deform", args->no_deform,
                "Sparse loops correct the trajectory but do not bend the dense map");
  sub->add_flag("--no-render", args->no_render, "Do not write the PNG renders");
  sub->footer(
      "Writes OUT/trajectory.tum and OUT/trajectory.kitti (the hybrid poses, bent with the map at "
      "each loop), OUT/sparse_trajectory.tum, OUT/map.ply (stable surfels), OUT/loops.csv (each "
      "sparse loop as the dense side handled it), OUT/timing.csv (per stage), OUT/summary.json "
      "and PNG renders.\n\nExample:\n"
      "  hsdslam synth --preset short --size 620x188 --out runs/short\n"
      "  hsdslam run runs/short --depth predicted --scale ground --out runs/short-hybrid");
  sub->callback([args] { RunCommand([args] { return RunHybrid(*args); }); });
}

}  // namespace hsdslam::app
