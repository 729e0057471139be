// hsdslam view: a run's outputs as one self-contained HTML page (viewer/viewer_export.h).
#include <filesystem>
#include <iostream>
#include <memory>
#include <string>

#include "apps/hsdslam/commands.h"
#include "viewer/viewer_export.h"

namespace hsdslam::app {

namespace {

struct ViewArgs {
  std::string dir;
  std::string out;
  std::string ref;
  std::string gt;
  bool no_images = false;
  bool no_ref = false;
  viewer::ViewerOptions options;
};

int RunView(const ViewArgs& args) {
  args.options.Check();
  const std::filesystem::path file = args.out.empty()
                                         ? std::filesystem::path(args.dir) / "viewer.html"
                                         : std::filesystem::path(args.out);
  viewer::ViewerSources sources;
  sources.reference = args.ref;
  sources.gt = args.gt;
  sources.images = !args.no_images;
  sources.sequence_reference = !args.no_ref;
  const size_t bytes = viewer::WriteViewer(args.dir, file, sources, args.options);
  std::cout << "wrote " << file.string() << " (" << bytes / 1024 << " KiB)\n";
  return 0;
}

}  // namespace

void AddViewCommand(CLI::App& app) {
  auto args = std::make_shared<ViewArgs>();
  auto* sub = app.add_subcommand(
      "view",
      "Write one self-contained HTML page (three.js inlined; opens from file:// with no network) "
      "showing a run's surfel map, trajectories, keyframes, loops and camera images");
  sub->add_option("OUT_DIR", args->dir, "Output folder of run, dense or sparse")
      ->required()
      ->check(CLI::ExistingDirectory);
  sub->add_option("--out", args->out, "The page to write (default OUT_DIR/viewer.html)");
  sub->add_option(
         "--ref", args->ref,
         "Reference surface (PLY, e.g. a render's surface.ply): colour the map by the "
         "distance of each point to its nearest reference point; default: the run's sequence's "
         "surface.ply when it has one (rendered drives do)")
      ->check(CLI::ExistingFile);
  sub->add_option("--gt", args->gt,
                  "Ground truth (TUM or KITTI), aligned onto the estimate (SE3); default: the "
                  "sequence's own, when summary.json names a sequence that has it")
      ->check(CLI::ExistingFile);
  sub->add_option("--max-points", args->options.max_points,
                  "Largest map drawn; bigger maps keep an even stride of their points (about 16 "
                  "bytes of page per point)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--max-images", args->options.max_images,
                  "Camera thumbnails, spread evenly over the trajectory (0 = none)")
      ->capture_default_str();
  sub->add_option("--thumbnail-width", args->options.thumbnail_width, "Thumbnail width (px)")
      ->check(CLI::Range(16, 4096))
      ->capture_default_str();
  sub->add_flag("--no-images", args->no_images, "No camera thumbnails");
  sub->add_flag("--no-ref", args->no_ref, "No error colouring from the sequence's surface.ply");
  sub->footer(
      "Limits: maps above --max-points are decimated by stride; thumbnails stop at 8 MB of JPEG.\n"
      "Examples:\n"
      "  hsdslam view out/\n"
      "  hsdslam view out/ --ref renders/loop/sequences/00/surface.ply --out loop.html");
  sub->callback([args] { RunCommand([args] { return RunView(*args); }); });
}

}  // namespace hsdslam::app
