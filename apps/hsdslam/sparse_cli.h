// Pieces shared by the tracking commands (`sparse`, `run`, `dense`).
#pragma once

#include <CLI/CLI.hpp>
#include <cstddef>
#include <nlohmann/json.hpp>
#include <string>

#include "apps/hsdslam/viewer_cli.h"
#include "depth/depth_source.h"
#include "geometry/pinhole_camera.h"
#include "io/sequence.h"
#include "pipeline/sequence_runner.h"
#include "pipeline/slam_systems.h"
#include "pipeline/stop_signal.h"
#include "sparse/sparse_slam.h"

namespace hsdslam::app {

// The options of every command that runs the sparse tracker.
struct SparseCliOptions {
  size_t frames = 0;  // 0 = all
  size_t first = 0;
  std::string vocab;
  size_t vocab_frames = 20;
  int features = 0;           // 0: 1000 below 1000 px width, else 2000
  double depth_weight = 0.0;  // 0: by depth source (pipeline::DefaultDepthWeight)
  double th_depth = sparse::SparseSlamOptions{}.th_depth;
  double depth_edge = -1.0;  // < 0: by depth source (pipeline::DefaultDepthEdge)
  double baseline = 0.0;  // 0: the sequence's own, else the virtual bf
  bool free_running = false;
  bool no_loops = false;
  size_t ba_lag = sparse::SparseSlamOptions{}.ba_lag_frames;
  int ba_window = sparse::LocalBAOptions{}.max_keyframes;
  int ba_fixed = sparse::LocalBAOptions{}.max_fixed_keyframes;
};

void AddSparseCliOptions(CLI::App& sub, SparseCliOptions& options);

// The tracker's options from the flags, their 0s (features, depth weight) and the depth-edge
// test's -1 resolved for the sequence's camera and the depth source.
void ApplySparseCliOptions(const SparseCliOptions& cli, const io::Sequence& seq,
                           const std::string& depth_source, sparse::SparseSlamOptions* options);

// The stereo baseline the tracker gets: --baseline, else the sequence's (0: virtual).
double ResolvedBaseline(const SparseCliOptions& cli, const io::Sequence& seq);

// --save-map / --load-map / --localize (maps in a folder: sparse.map, surfels.map, hybrid.map,
// vocabulary.voc).
struct MapCliOptions {
  std::string save_map;
  std::string load_map;
  bool localize = false;
};
// `can_load`: the command offers --load-map and --localize (not `dense`: it cannot relocalise).
void AddMapCliOptions(CLI::App& sub, MapCliOptions& options, bool can_load);
// The vocabulary file of a run: `file`, else the one saved beside a loaded map (the map's BoW
// vectors only mean something in the vocabulary they were made with).
std::string VocabularyFileFor(const std::string& file, const MapCliOptions& maps);

// A tracking command's run as configured: the effective configuration (defaults, then the
// file, then the flags; see config_cli.h), its frame range and its depth source. The commands
// differ only in the system they build from it.
struct ResolvedRun {
  nlohmann::json config;
  size_t first = 0, frames = 0;
  depth::DepthSourceOptions depth;

  // The depth source, built and checked against `seq`; `out` must be set (it is not needed
  // for --print-config, so it is checked here).
  std::unique_ptr<depth::DepthSource> OpenDepth(const io::Sequence& seq,
                                                const std::string& out) const;
  // The vocabulary the configuration names (else the one beside a loaded map), or one trained
  // on the run's first frames.
  pipeline::VocabularyChoice Vocabulary(const io::Sequence& seq,
                                        const sparse::OrbExtractorOptions& orb,
                                        const MapCliOptions& maps) const;
  // Runs the frame range of `seq` through `system` into `out` (the SequenceRunner), writing
  // the configuration to OUT/config.json first, loading and saving `maps`, OUT/viewer.html
  // (`viewer`) last, and stopping cleanly on `stop`. Returns the exit status: 0, or 130 when
  // interrupted.
  int Run(const io::Sequence& seq, depth::DepthSource& depth, pipeline::SlamSystem& system,
          const std::string& out, const pipeline::StopOnSignals& stop, const MapCliOptions& maps,
          const ViewerCliOptions& viewer) const;
};

ResolvedRun ResolveRun(const nlohmann::json& defaults, const nlohmann::json& from_flags,
                       const std::string& config_file, const io::Sequence& seq);

}  // namespace hsdslam::app
