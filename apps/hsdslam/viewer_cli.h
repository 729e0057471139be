// The viewer page the tracking commands (`run`, `dense`, `sparse`) write into their output.
#pragma once

#include <CLI/CLI.hpp>
#include <cstddef>
#include <filesystem>

#include "io/sequence.h"
#include "pipeline/sequence_runner.h"

namespace hsdslam::app {

struct ViewerCliOptions {
  bool no_viewer = false;
  size_t every = 0;  // frames between refreshes during the run; 0 = only at the end
};

void AddViewerCliOptions(CLI::App& sub, ViewerCliOptions& options);

// Sets the runner's refresh hook (--viewer-every) to rewrite OUT/viewer.html from the files
// written so far.
void ApplyViewerCliOptions(const ViewerCliOptions& cli, const io::Sequence& seq,
                           pipeline::SequenceRunnerOptions* options);

// Writes OUT/viewer.html at the end of a run (with camera images, and the error colouring when
// the sequence has a reference surface.ply). A failure is a warning: the run's results stand.
void WriteRunViewer(const ViewerCliOptions& cli, const io::Sequence& seq,
                    const std::filesystem::path& out);

}  // namespace hsdslam::app
