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
  double depth_edge = sparse::SparseSlamOptions{}.depth_edge_threshold;
  double baseline = 0.0;  // 0: the sequence's own, else the virtual bf
  bool free_running = false;
  bool no_loops = false;
  size_t ba_lag = sparse::SparseSlamOptions{}.ba_lag_frames;
  int ba_window = sparse::LocalBAOptions{}.max_keyframes;
  int ba_fixed = sparse::LocalBAOptions{}.max_fixed_keyframes;
};

void AddSparseCliOptions(CLI::App& sub, SparseCliOptions& options);

// The tracker's options from the flags, their 0s (features, depth weight) resolved for the
// sequence's camera and the depth source.
void ApplySparseCliOptions(const SparseCliOptions& cli, const io::Sequence& seq,
                           const std::string& depth_source, sparse::SparseSlamOptions* options);

// The stereo baseline the tracker gets: --baseline, else the sequence's (0: virtual).
double ResolvedBaseline(const SparseCliOptions& cli, const io::Sequence& seq);

// Runs frames [first, first + frames) (frames 0: to the end) of `seq` through `system` into `out`
// (the SequenceRunner), stopping cleanly on `stop`. Returns the exit status: 0, or 130 when
// interrupted.
// `config` (the effective configuration) is written to OUT/config.json first; OUT/viewer.html
// (`viewer`) last.
int RunSequence(const io::Sequence& seq, depth::DepthSource& depth, pipeline::SlamSystem& system,
                size_t first, size_t frames, const std::string& out, const nlohmann::json& config,
                const pipeline::StopOnSignals& stop, const ViewerCliOptions& viewer);

// The frame range of a configuration ("first", "frames"), checked against the sequence.
void ReadRange(const nlohmann::json& config, const io::Sequence& seq, size_t* first,
               size_t* frames);

}  // namespace hsdslam::app
