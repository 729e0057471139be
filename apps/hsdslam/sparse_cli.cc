#include "apps/hsdslam/sparse_cli.h"

#include <fmt/format.h>

#include <algorithm>

#include "apps/hsdslam/config_cli.h"
#include "apps/hsdslam/json_file.h"
#include "pipeline/options_json.h"

namespace hsdslam::app {

void AddSparseCliOptions(CLI::App& sub, SparseCliOptions& o) {
  sub.add_option("--frames", o.frames, "Number of frames to process (0 = all)")
      ->capture_default_str();
  sub.add_option("--first", o.first, "First frame to process")->capture_default_str();
  sub.add_option("--vocab", o.vocab,
                 "Vocabulary file (hsdslam vocab train); default: train on the first frames");
  sub.add_option("--vocab-frames", o.vocab_frames,
                 "Frames used to train the vocabulary when --vocab is not given")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub.add_option("--features", o.features,
                 "ORB features per frame (0: 1000, or 2000 for images wider than 1000 px)")
      ->capture_default_str();
  sub.add_option("--depth-weight", o.depth_weight,
                 "Trust in depth relative to ORB-SLAM's virtual stereo (its residual's sigma "
                 "shrinks by this factor; 0: 10 for --depth gt, else 1)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  sub.add_option("--ba-lag", o.ba_lag,
                 "Deterministic mode: frames tracked while a keyframe's local BA solves before it "
                 "is written back (1: wait for local mapping at the next frame)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub.add_option("--ba-window", o.ba_window,
                 "Keyframes optimised by one local BA (the new one and its best covisibles)")
      ->check(CLI::Range(2, 1000))
      ->capture_default_str();
  sub.add_option("--ba-fixed", o.ba_fixed,
                 "Fixed keyframes of one local BA (observers of its points outside the window)")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  sub.add_option("--depth-edge", o.depth_edge,
                 "Drop keypoint depth where inverse depth around it is not locally planar by "
                 "more than this fraction (silhouettes, holes; 0 keeps all; -1: 0.03 for network, "
                 "predicted and file depth, else 0)")
      ->check(CLI::Range(-1.0, 1.0))
      ->capture_default_str();
  sub.add_option("--th-depth", o.th_depth,
                 "Close/far split as a multiple of the baseline (ORB-SLAM ThDepth)")
      ->capture_default_str();
  sub.add_option("--baseline", o.baseline,
                 "Baseline in metres for uR = u - b*fx/d (0: the sequence's, else 40 / fx)")
      ->capture_default_str();
  sub.add_flag("--free-running", o.free_running,
               "Let tracking and local mapping race as in ORB-SLAM (a little faster, but the "
               "output changes from run to run); by default tracking waits for local mapping");
  sub.add_flag("--no-loops", o.no_loops,
               "Disable loop closing (on by default: place recognition, loop correction, "
               "essential graph and global BA)");
}

void ApplySparseCliOptions(const SparseCliOptions& cli, const io::Sequence& seq,
                           const std::string& depth_source, sparse::SparseSlamOptions* options) {
  options->orb.num_features =
      cli.features > 0 ? cli.features : (seq.Camera().width() > 1000 ? 2000 : 1000);
  options->th_depth = cli.th_depth;
  options->depth_edge_threshold =
      cli.depth_edge >= 0 ? cli.depth_edge : pipeline::DefaultDepthEdge(depth_source);
  options->tracking.fps = seq.RateHz() > 0 ? seq.RateHz() : 30.0;
  options->deterministic = !cli.free_running;
  options->loops.deterministic = options->deterministic;  // so --print-config shows what runs
  options->loops.enabled = !cli.no_loops;
  options->depth_weight =
      cli.depth_weight > 0 ? cli.depth_weight : pipeline::DefaultDepthWeight(depth_source);
  options->ba_lag_frames = cli.ba_lag;
  options->mapping.ba.max_keyframes = cli.ba_window;
  options->mapping.ba.max_fixed_keyframes = cli.ba_fixed;
}

double ResolvedBaseline(const SparseCliOptions& cli, const io::Sequence& seq) {
  return cli.baseline > 0 ? cli.baseline : seq.Baseline();
}

void AddMapCliOptions(CLI::App& sub, MapCliOptions& o, bool can_load) {
  sub.add_option("--save-map", o.save_map,
                 "Folder to save the maps to at the end (sparse.map, surfels.map, hybrid.map, vocabulary.voc)");
  if (!can_load) return;
  sub.add_option("--load-map", o.load_map,
                 "Folder of maps saved by --save-map to continue from: tracking relocalises into "
                 "the map and reports poses in its frame (uses the folder's vocabulary.voc unless "
                 "--vocab is given)");
  sub.add_flag("--localize", o.localize,
               "With --load-map: track against the loaded map without changing it (no keyframes, "
               "local mapping or loop closing; run: no fusion into the surfel map)");
}

std::string VocabularyFileFor(const std::string& file, const MapCliOptions& maps) {
  if (!file.empty() || maps.load_map.empty()) return file;
  return (std::filesystem::path(maps.load_map) / "vocabulary.voc").string();
}

ResolvedRun ResolveRun(const nlohmann::json& defaults, const nlohmann::json& from_flags,
                       const std::string& config_file, const io::Sequence& seq) {
  ResolvedRun run;
  run.config = EffectiveConfig(defaults, from_flags, config_file);
  run.first = run.config.at("first").get<size_t>();
  run.frames = run.config.at("frames").get<size_t>();
  pipeline::CheckedEndFrame(seq, run.first, run.frames);
  pipeline::MergeJson(run.config.at("depth"), "depth", &run.depth);
  return run;
}

std::unique_ptr<depth::DepthSource> ResolvedRun::OpenDepth(const io::Sequence& seq,
                                                           const std::string& out) const {
  if (out.empty()) throw std::invalid_argument("--out DIR is required");
  std::unique_ptr<depth::DepthSource> source = depth::MakeDepthSource(depth);
  source->CheckSequence(seq);
  return source;
}

pipeline::VocabularyChoice ResolvedRun::Vocabulary(const io::Sequence& seq,
                                                   const sparse::OrbExtractorOptions& orb,
                                                   const MapCliOptions& maps) const {
  const nlohmann::json& v = config.at("vocabulary");
  return pipeline::LoadOrTrainVocabulary(VocabularyFileFor(v.at("file").get<std::string>(), maps),
                                         seq, first, pipeline::CheckedEndFrame(seq, first, frames),
                                         v.at("train_frames").get<size_t>(), orb);
}

int ResolvedRun::Run(const io::Sequence& seq, depth::DepthSource& source,
                     pipeline::SlamSystem& system, const std::string& out,
                     const pipeline::StopOnSignals& stop, const MapCliOptions& maps,
                     const ViewerCliOptions& viewer) const {
  WriteJsonFile(std::filesystem::path(out) / "config.json", config);
  pipeline::SequenceRunnerOptions options;
  options.out = out;
  options.first = first;
  options.frames = frames;
  options.save_map = maps.save_map;
  options.load_map = maps.load_map;
  options.localize = maps.localize;
  ApplyViewerCliOptions(viewer, seq, &options);
  pipeline::SequenceRunner runner(seq, source, options);
  const nlohmann::json summary = runner.Run(system, stop.flag());
  WriteRunViewer(viewer, seq, out);
  return summary.value("interrupted", false) ? 130 : 0;
}

}  // namespace hsdslam::app
