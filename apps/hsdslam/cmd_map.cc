// `hsdslam map DIR [--resave OUT_DIR]`: what a folder written by --save-map holds (surfel counts,
// the frame time, the files' sizes), and with --resave the surfel map loaded and saved again
// (a loaded map must save byte-identical: a check that nothing is lost on the way).
#include <fmt/format.h>

#include <filesystem>
#include <memory>
#include <string>

#include "apps/hsdslam/commands.h"
#include "dense/surfel_map_io.h"
#include "io/error.h"

namespace hsdslam::app {

namespace {

namespace fs = std::filesystem;

struct MapArgs {
  std::string dir;
  std::string resave;
};

int RunMap(const MapArgs& args) {
  const fs::path dir = args.dir;
  if (!fs::is_directory(dir)) throw io::IoError(dir, "no such map folder");
  for (const char* f : {"sparse.map", "vocabulary.voc", "surfels.map", "hybrid.map"}) {
    if (fs::exists(dir / f)) fmt::print("{}: {} bytes\n", f, fs::file_size(dir / f));
  }
  if (!fs::exists(dir / "surfels.map")) return 0;
  const dense::LoadedSurfelMap m = dense::LoadSurfelMap(dir / "surfels.map");
  fmt::print("surfels: {} ({} stable) in {} blocks, saved at frame time {}\n", m.map.size(),
             m.map.CountStable(), m.map.NumBlocks(), m.now);
  if (!args.resave.empty()) {
    fs::create_directories(args.resave);
    dense::SaveSurfelMap(fs::path(args.resave) / "surfels.map", m.map, m.now);
    fmt::print("saved again to {}\n", (fs::path(args.resave) / "surfels.map").string());
  }
  return 0;
}

}  // namespace

void AddMapCommand(CLI::App& app) {
  auto args = std::make_shared<MapArgs>();
  CLI::App* sub = app.add_subcommand("map", "What a --save-map folder holds; --resave checks it");
  sub->add_option("dir", args->dir, "Folder written by --save-map")->required();
  sub->add_option("--resave", args->resave,
                  "Load the surfel map and save it again into this folder");
  sub->footer(
      "Example:\n  hsdslam map runs/lap1/map --resave /tmp/again && cmp "
      "runs/lap1/map/surfels.map /tmp/again/surfels.map");
  sub->callback([args] { RunCommand([&] { return RunMap(*args); }); });
}

}  // namespace hsdslam::app
