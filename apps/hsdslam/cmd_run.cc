// `hsdslam run SEQUENCE --out DIR [--depth SOURCE]`: the hybrid system. The sparse tracker's pose
// starts the dense frame-to-model alignment, the refined pose fuses the frame into the surfel
// map, and sparse loop closures bend the map through a deformation graph.
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/config_cli.h"
#include "apps/hsdslam/depth_cli.h"
#include "apps/hsdslam/sparse_cli.h"
#include "apps/hsdslam/viewer_cli.h"
#include "io/sequence.h"
#include "io/undistorted_sequence.h"
#include "pipeline/hybrid_slam.h"
#include "pipeline/options_json.h"
#include "pipeline/sequence_runner.h"
#include "pipeline/slam_systems.h"
#include "pipeline/stop_signal.h"

namespace hsdslam::app {

namespace {

struct RunArgs {
  std::string sequence;
  std::string out;
  ViewerCliOptions viewer;
  float max_depth = 0.0f;  // 0: the depth source's default (dense::DefaultMaxDepth)
  float icp_max_rms = dense::TrackerOptions{}.max_icp_rms_sigma;
  std::string mode = pipeline::HybridModeName(pipeline::HybridSlamOptions{}.mode);
  float c_stable = 0.0f;  // 0: the depth source's default (dense::ResolveDepthNoise)
  float w_rgb = dense::TrackerOptions{}.w_rgb;  // ICP only by default (TrackerOptions::w_rgb)
  int node_every = pipeline::LoopDeformationOptions().node_every_n_surfels;
  bool no_deform = false;
  bool local_loops = false;
  bool no_render = false;
  SparseCliOptions sparse;
  DepthCliOptions depth;
  ConfigCli config;
  MapCliOptions maps;
};

// Every option of a hybrid run, resolved for the sequence, as JSON (see config_cli.h).
nlohmann::json HybridConfig(const RunArgs& args, const io::Sequence& seq) {
  const depth::DepthSourceOptions depth = ResolveDepthOptions(args.depth, seq);
  pipeline::HybridSlamOptions options;
  ApplySparseCliOptions(args.sparse, seq, depth.source, &options.sparse);
  const std::optional<pipeline::HybridMode> mode = pipeline::ParseHybridMode(args.mode);
  if (!mode) throw std::invalid_argument("--mode must be O, H, H+L, dense or sparse");
  options.mode = *mode;
  // The dense side as `hsdslam dense` runs it (ICP only unless --w-rgb: colour is not registered
  // to depth on every dataset; see TrackerOptions::w_rgb).
  options.dense.tracker.w_rgb = args.w_rgb;
  options.dense.tracker.max_icp_rms_sigma = args.icp_max_rms;
  // Noise, stable threshold and cut-off follow the depth source unless set (0 = the source's).
  dense::MarkDepthNoiseFromSource(&options.dense);
  options.dense.map.c_stable = args.c_stable;
  options.dense.preprocess.max_depth = args.max_depth;
  options.dense.prediction_max_depth = args.max_depth;
  options.deform_on_loops = !args.no_deform;
  options.deformation.node_every_n_surfels = args.node_every;
  options.dense.local_loop.enabled = args.local_loops;
  return {{"command", "run"},
          {"first", args.sparse.first},
          {"frames", args.sparse.frames},
          {"vocabulary", {{"file", args.sparse.vocab}, {"train_frames", args.sparse.vocab_frames}}},
          {"baseline", ResolvedBaseline(args.sparse, seq)},
          {"render", !args.no_render},
          {"depth", pipeline::ToJson(depth)},
          {"hybrid", pipeline::ToJson(options)}};
}

int RunHybrid(const RunArgs& args, const RunArgs& defaults) {
  const pipeline::StopOnSignals stop;  // before the tracker starts its threads
  // The dense side needs an undistorted camera (TUM freiburg1/2): remove the distortion once.
  const std::unique_ptr<io::Sequence> seq = io::UndistortIfNeeded(io::OpenSequence(args.sequence));
  const ResolvedRun run =
      ResolveRun(HybridConfig(defaults, *seq), HybridConfig(args, *seq), args.config.file, *seq);
  pipeline::HybridSlamOptions options;
  pipeline::MergeJson(run.config.at("hybrid"), "hybrid", &options);
  if (args.config.print) {
    pipeline::HybridSlamOptions checked = options;  // the source's noise is not known yet
    dense::ResolveDepthNoise(io::DepthNoiseModel::Exact(), &checked.dense);
    checked.Check();
    PrintConfig(run.config);
    return 0;
  }
  const std::unique_ptr<depth::DepthSource> depth_source = run.OpenDepth(*seq, args.out);
  dense::ResolveDepthNoise(depth_source->Noise(*seq), &options.dense);
  options.Check();
  pipeline::HybridSystem system(*seq, run.config.at("baseline").get<double>(),
                                run.Vocabulary(*seq, options.sparse.orb, args.maps), options,
                                {.enabled = run.config.at("render").get<bool>()});
  return run.Run(*seq, *depth_source, system, args.out, stop, args.maps, args.viewer);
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
  sub->add_option("--out", args->out, "Output folder (not needed with --print-config)");
  AddViewerCliOptions(*sub, args->viewer);
  AddDepthOptions(*sub, args->depth);
  AddSparseCliOptions(*sub, args->sparse);
  sub->add_option("--depth-cutoff", args->max_depth,
                  "Fuse and track only depth up to this (m; 0 = the depth source's default: 40 "
                  "for network/predicted, 80 otherwise)")
      ->check(CLI::NonNegativeNumber)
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
                  "for sensor/LiDAR, 3 for network/predicted/stereo/gt)")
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
  sub->add_flag("--no-deform", args->no_deform,
                "Sparse loops correct the trajectory but do not bend the dense map");
  sub->add_flag("--local-loops", args->local_loops,
                "Modes H+L and dense: try ElasticFusion's local loop closure (active against "
                "inactive model) on frames without a sparse loop (off by default: it made the "
                "default loop's map worse, docs/BENCHMARKS.md)");
  sub->add_flag("--no-render", args->no_render, "Do not write the PNG renders");
  AddConfigOptions(*sub, args->config);
  AddMapCliOptions(*sub, args->maps, true);
  sub->footer(
      "Writes OUT/trajectory.tum and OUT/trajectory.kitti (the hybrid poses, bent with the map at "
      "each loop), OUT/sparse_trajectory.tum, OUT/map.ply (stable surfels), OUT/loops.csv (each "
      "sparse loop as the dense side handled it), OUT/frames.csv (per-frame status and stage "
      "times), OUT/trajectory_online.tum, OUT/summary.json and PNG renders. Ctrl-C stops after "
      "the current frame and still writes every output.\n\nExample:\n"
      "  hsdslam synth --preset short --size 620x188 --out runs/short\n"
      "  hsdslam run runs/short --depth predicted --scale ground --out runs/short-hybrid");
  const auto defaults = std::make_shared<const RunArgs>(*args);
  sub->callback([args, defaults] { RunCommand([&] { return RunHybrid(*args, *defaults); }); });
}

}  // namespace hsdslam::app
