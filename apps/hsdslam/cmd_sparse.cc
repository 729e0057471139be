// `hsdslam sparse SEQUENCE --out DIR [--depth SOURCE] [--frames N] [--vocab FILE]`: sparse
// ORB-SLAM3-style RGB-D tracking, local mapping and loop closing, with trajectories, keyframes,
// map points, loops, per-frame timing and a summary.
#include <memory>
#include <stdexcept>
#include <string>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/config_cli.h"
#include "apps/hsdslam/depth_cli.h"
#include "apps/hsdslam/sparse_cli.h"
#include "apps/hsdslam/viewer_cli.h"
#include "io/sequence.h"
#include "pipeline/options_json.h"
#include "pipeline/sequence_runner.h"
#include "pipeline/slam_systems.h"
#include "pipeline/stop_signal.h"
#include "sparse/sparse_slam.h"

namespace hsdslam::app {

namespace {

struct SparseArgs {
  std::string sequence;
  std::string out;
  ViewerCliOptions viewer;
  SparseCliOptions sparse;
  DepthCliOptions depth;
  ConfigCli config;
  MapCliOptions maps;
};

// Every option of a sparse run, resolved for the sequence, as JSON (see config_cli.h).
nlohmann::json SparseConfig(const SparseArgs& args, const io::Sequence& seq) {
  const depth::DepthSourceOptions depth = ResolveDepthOptions(args.depth, seq);
  sparse::SparseSlamOptions options;
  ApplySparseCliOptions(args.sparse, seq, depth.source, &options);
  return {{"command", "sparse"},
          {"first", args.sparse.first},
          {"frames", args.sparse.frames},
          {"vocabulary", {{"file", args.sparse.vocab}, {"train_frames", args.sparse.vocab_frames}}},
          {"baseline", ResolvedBaseline(args.sparse, seq)},
          {"depth", pipeline::ToJson(depth)},
          {"sparse", pipeline::ToJson(options)}};
}

int RunSparse(const SparseArgs& args, const SparseArgs& defaults) {
  const pipeline::StopOnSignals stop;  // before the tracker starts its threads
  const std::unique_ptr<io::Sequence> seq = io::OpenSequence(args.sequence);
  const ResolvedRun run =
      ResolveRun(SparseConfig(defaults, *seq), SparseConfig(args, *seq), args.config.file, *seq);
  sparse::SparseSlamOptions options;
  pipeline::MergeJson(run.config.at("sparse"), "sparse", &options);
  options.Check();
  if (args.config.print) {
    PrintConfig(run.config);
    return 0;
  }
  const std::unique_ptr<depth::DepthSource> depth_source = run.OpenDepth(*seq, args.out);
  pipeline::SparseSystem system(seq->Camera(), run.config.at("baseline").get<double>(),
                                run.Vocabulary(*seq, options.orb, args.maps), options);
  return run.Run(*seq, *depth_source, system, args.out, stop, args.maps, args.viewer);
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
  sub->add_option("--out", args->out, "Output folder (not needed with --print-config)");
  AddViewerCliOptions(*sub, args->viewer);
  AddSparseCliOptions(*sub, args->sparse);
  AddDepthOptions(*sub, args->depth);
  AddConfigOptions(*sub, args->config);
  AddMapCliOptions(*sub, args->maps, true);
  sub->footer(
      "Writes trajectory.tum (lost frames left out), trajectory.kitti (one line per frame), "
      "trajectory_online.tum, frames.csv (per-frame status and timing), keyframes.tum, "
      "map_points.ply, loops.csv and summary.json to --out. Ctrl-C stops after the current "
      "frame and still writes every output.\n\n"
      "Example:\n"
      "  hsdslam sparse ../shared/data/7scenes --depth sensor --frames "
      "300 --out runs/7s");
  const auto defaults = std::make_shared<const SparseArgs>(*args);
  sub->callback([args, defaults] { RunCommand([&] { return RunSparse(*args, *defaults); }); });
}

}  // namespace hsdslam::app
