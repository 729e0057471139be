#include "apps/hsdslam/viewer_cli.h"

#include <spdlog/spdlog.h>

#include <exception>

#include "viewer/viewer_export.h"

namespace hsdslam::app {

namespace {

// The page from OUT's files; `at_end` adds the camera images and the reference surface (a
// render's surface.ply beside its frames), left out of the cheap refreshes during a run.
void WritePage(const io::Sequence& seq, const std::filesystem::path& out, bool at_end) {
  viewer::ViewerSources sources;
  sources.sequence = seq.Root();
  sources.images = at_end;
  sources.sequence_reference = at_end;
  try {
    const size_t bytes = viewer::WriteViewer(out, out / "viewer.html", sources, {});
    if (at_end) spdlog::info("wrote {} ({} KiB)", (out / "viewer.html").string(), bytes / 1024);
  } catch (const std::exception& e) {
    spdlog::warn("viewer.html not written: {}", e.what());
  }
}

}  // namespace

void AddViewerCliOptions(CLI::App& sub, ViewerCliOptions& o) {
  sub.add_flag("--no-viewer", o.no_viewer,
               "Do not write OUT/viewer.html (the browser viewer, see `hsdslam view`)");
  sub.add_option("--viewer-every", o.every,
                 "Rewrite OUT/viewer.html every N frames during the run (trajectory so far; the "
                 "map appears at the end); 0 = only at the end")
      ->capture_default_str();
}

void ApplyViewerCliOptions(const ViewerCliOptions& cli, const io::Sequence& seq,
                           pipeline::SequenceRunnerOptions* options) {
  if (cli.no_viewer || cli.every == 0) return;
  options->refresh_every = cli.every;
  const std::filesystem::path out = options->out;
  options->on_refresh = [&seq, out](size_t) { WritePage(seq, out, false); };
}

void WriteRunViewer(const ViewerCliOptions& cli, const io::Sequence& seq,
                    const std::filesystem::path& out) {
  if (!cli.no_viewer) WritePage(seq, out, true);
}

}  // namespace hsdslam::app
