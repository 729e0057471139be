// hsdslam dense: dense-only RGB-D SLAM (ElasticFusion mode without loop closure): frame-to-model
// tracking from a constant-velocity prediction of the pose and surfel fusion, writing the
// trajectory, the map, timings and PNG renders.
#include <memory>
#include <stdexcept>
#include <string>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/config_cli.h"
#include "apps/hsdslam/depth_cli.h"
#include "apps/hsdslam/sparse_cli.h"
#include "apps/hsdslam/viewer_cli.h"
#include "dense/dense_slam.h"
#include "io/sequence.h"
#include "io/undistorted_sequence.h"
#include "pipeline/options_json.h"
#include "pipeline/sequence_runner.h"
#include "pipeline/slam_systems.h"
#include "pipeline/stop_signal.h"

namespace hsdslam::app {
namespace {

struct DenseArgs {
  std::string sequence;
  std::string out;
  ViewerCliOptions viewer;
  DepthCliOptions depth;
  size_t frames = 0;  // 0 = all
  size_t first = 0;
  // The library's defaults (the reasons are in dense/frame_to_model_tracker.h, dense_slam.h).
  float max_depth = 0.0f;  // 0: the depth source's default (dense::DefaultMaxDepth)
  float w_rgb = dense::TrackerOptions{}.w_rgb;  // ICP only: see TrackerOptions::w_rgb
  float icp_dist = dense::TrackerOptions{}.icp_max_dist_m;
  float icp_dist_rel = dense::TrackerOptions{}.icp_max_dist_rel;
  float icp_huber = dense::TrackerOptions{}.icp_huber_sigma;
  bool no_velocity_prior = !dense::DenseSlamOptions{}.constant_velocity_prior;
  int bootstrap_steps = dense::DenseSlamOptions{}.bootstrap_forward_steps;
  bool no_render = false;
  bool keep_repeated = !dense::DenseSlamOptions{}.skip_repeated_depth;
  float stable_coverage = -1.0f;  // the depth source's (dense::DefaultStableTrackingCoverage)
  bool prealign = false;
  bool filtered_vertices = false;
  ConfigCli config;
  MapCliOptions maps;
};

// Every option of a dense run, resolved for the sequence, as JSON (see config_cli.h).
nlohmann::json DenseConfig(const DenseArgs& args, const io::Sequence& seq) {
  dense::DenseSlamOptions options;
  options.tracker.w_rgb = args.w_rgb;
  options.tracker.icp_max_dist_m = args.icp_dist;
  options.tracker.icp_max_dist_rel = args.icp_dist_rel;
  options.tracker.icp_huber_sigma = args.icp_huber;
  options.constant_velocity_prior = !args.no_velocity_prior;
  options.bootstrap_forward_steps = args.bootstrap_steps;
  options.skip_repeated_depth = !args.keep_repeated;
  options.tracker.rotation_prealign = args.prealign;
  options.tracker.filtered_live_vertices = args.filtered_vertices;
  // Noise, stable threshold and cut-off follow the depth source unless set (0 = the source's).
  dense::MarkDepthNoiseFromSource(&options);
  options.preprocess.max_depth = args.max_depth;
  options.prediction_max_depth = args.max_depth;
  options.stable_tracking_coverage = args.stable_coverage;
  return {{"command", "dense"},
          {"first", args.first},
          {"frames", args.frames},
          {"render", !args.no_render},
          {"depth", pipeline::ToJson(ResolveDepthOptions(args.depth, seq))},
          {"dense", pipeline::ToJson(options)}};
}

int RunDense(const DenseArgs& args, const DenseArgs& defaults) {
  const pipeline::StopOnSignals stop;
  // The dense side needs an undistorted camera (TUM freiburg1/2): remove the distortion once.
  const auto seq = io::UndistortIfNeeded(io::OpenSequence(args.sequence));
  const ResolvedRun run =
      ResolveRun(DenseConfig(defaults, *seq), DenseConfig(args, *seq), args.config.file, *seq);
  dense::DenseSlamOptions options;
  pipeline::MergeJson(run.config.at("dense"), "dense", &options);
  if (args.config.print) {
    dense::DenseSlamOptions checked = options;  // the source's noise is not known yet
    dense::ResolveDepthNoise(io::DepthNoiseModel::Exact(), &checked);
    checked.Check();
    PrintConfig(run.config);
    return 0;
  }
  const std::unique_ptr<depth::DepthSource> source = run.OpenDepth(*seq, args.out);
  dense::ResolveDepthNoise(source->Noise(*seq), &options);
  options.Check();
  pipeline::DenseSystem system(seq->Camera(), options,
                               {.enabled = run.config.at("render").get<bool>()});
  return run.Run(*seq, *source, system, args.out, stop, args.maps, args.viewer);
}

}  // namespace

void AddDenseCommand(CLI::App& app) {
  auto args = std::make_shared<DenseArgs>();
  args->depth.source = "sensor";
  auto* sub = app.add_subcommand(
      "dense",
      "Dense-only RGB-D SLAM: surfel fusion with frame-to-model tracking (no loop closure)");
  sub->add_option("SEQUENCE", args->sequence, "Sequence folder (7-Scenes, TUM RGB-D, KITTI, ...)")
      ->required();
  sub->add_option("--out", args->out, "Output folder (not needed with --print-config)");
  AddViewerCliOptions(*sub, args->viewer);
  AddDepthOptions(*sub, args->depth);
  sub->add_option("--frames", args->frames, "Number of frames to process (0 = all)")
      ->capture_default_str();
  sub->add_option("--first", args->first, "First frame to process")->capture_default_str();
  sub->add_option("--depth-cutoff", args->max_depth,
                  "Fuse and track only depth up to this (metres; 0 = the depth source's default: "
                  "40 for network/predicted, 80 otherwise; EF's indoor value is 3)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  sub->add_option("--w-rgb", args->w_rgb,
                  "Weight of the photometric term in the joint cost (the paper's 0.1; off by "
                  "default, see docs/BENCHMARKS.md)")
      ->capture_default_str();
  sub->add_option("--icp-dist", args->icp_dist, "ICP association distance gate (metres)")
      ->capture_default_str();
  sub->add_option("--icp-dist-rel", args->icp_dist_rel,
                  "ICP gate relative to depth: the gate is max(--icp-dist, this x depth); "
                  "outdoor depth reaches 80 m")
      ->capture_default_str();
  sub->add_option("--icp-huber", args->icp_huber,
                  "Huber threshold of the ICP residuals in standard deviations of the depth "
                  "source's noise (0 = least squares)")
      ->capture_default_str();
  sub->add_flag("--no-velocity-prior", args->no_velocity_prior,
                "Track from the previous pose (ElasticFusion) instead of the constant-velocity "
                "prediction; fails at driving speed");
  sub->add_option("--bootstrap-steps", args->bootstrap_steps,
                  "While no motion is known, forward/backward hypotheses of 0.5 m steps tried "
                  "when tracking from the previous pose fails (0 = off)")
      ->capture_default_str();
  sub->add_flag("--no-render", args->no_render, "Do not write the PNG renders");
  sub->add_flag("--keep-repeated-depth", args->keep_repeated,
                "Track and fuse a depth image identical to the previous one (by default such a "
                "repeated sensor frame gets the predicted pose and is skipped)");
  sub->add_option("--stable-coverage", args->stable_coverage,
                  "Track against stable surfels only while they cover this fraction of the image "
                  "(0 = always all active surfels; -1 = the depth source's default: 0 for gt, "
                  "0.5 otherwise)")
      ->check(CLI::Range(-1.0f, 1.0f))
      ->capture_default_str();
  sub->add_flag("--prealign", args->prealign, "Rotation-only photometric pre-alignment");
  sub->add_flag(
      "--filtered-vertices", args->filtered_vertices,
      "Track with points from the bilateral-filtered depth (EF) instead of the raw depth");
  AddConfigOptions(*sub, args->config);
  AddMapCliOptions(*sub, args->maps, false);
  sub->footer(
      "Writes OUT/trajectory.tum (tracked frames), OUT/trajectory.kitti (one line per frame), "
      "OUT/trajectory_online.tum, OUT/map.ply (stable surfels), OUT/frames.csv (per-frame "
      "status and timing), OUT/summary.json, and renders of the stable surfels from the last pose "
      "(OUT/render_final.png) and from above (OUT/render_birdseye.png). Ctrl-C stops after the "
      "current frame and still writes every output.\n\nExample:\n"
      "  hsdslam dense ../shared/data/7scenes --depth sensor --out runs/7scenes-dense");
  const auto defaults = std::make_shared<const DenseArgs>(*args);
  sub->callback([args, defaults] { RunCommand([&] { return RunDense(*args, *defaults); }); });
}

}  // namespace hsdslam::app
