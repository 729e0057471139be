// hsdslam synth: renders a driving sequence with complete ground truth (KITTI odometry layout).
#include <spdlog/spdlog.h>

#include <cstdio>
#include <memory>
#include <string>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/progress.h"
#include "synth/synth.h"

namespace hsdslam::app {

namespace {

struct SynthArgs {
  std::string out;
  std::string preset = "loop";
  size_t frames = 0;
  uint64_t seed = 1;
  std::string size = "1241x376";
  bool clean = false;
  bool no_lidar = false;
  bool no_shadows = false;
  double noise = -1, blur = -1;
};

void ParseSize(const std::string& text, int* w, int* h) {
  const auto x = text.find('x');
  size_t used_w = 0, used_h = 0;
  try {
    if (x == std::string::npos) throw std::invalid_argument("");
    *w = std::stoi(text.substr(0, x), &used_w);
    *h = std::stoi(text.substr(x + 1), &used_h);
  } catch (const std::exception&) {
    throw std::invalid_argument("--size must look like 1241x376, got '" + text + "'");
  }
  if (used_w != x || used_h != text.size() - x - 1) {
    throw std::invalid_argument("--size must look like 1241x376, got '" + text + "'");
  }
}

int RunSynth(const SynthArgs& a) {
  synth::SynthOptions o;
  o.preset = synth::ParsePreset(a.preset);
  o.frames = a.frames;
  o.seed = a.seed;
  ParseSize(a.size, &o.width, &o.height);
  o.lidar = !a.no_lidar;
  o.shadows = !a.no_shadows;
  if (a.clean) o.realism = synth::RealismOptions::Clean();
  if (a.noise >= 0) {
    o.realism.read_noise = a.noise;
    o.realism.shot_noise = a.noise == 0 ? 0.0 : o.realism.shot_noise;
  }
  if (a.blur >= 0) o.realism.shutter_s = a.blur / 1000.0;
  o.Check();
  if (synth::IsSynthOutput(a.out)) spdlog::info("replacing the previous synth output in {}", a.out);
  std::unique_ptr<ProgressBar> bar;
  const auto summary = synth::WriteSynthSequence(a.out, o, [&](size_t done, size_t total) {
    if (!bar) bar = std::make_unique<ProgressBar>("synth", total);
    bar->Update(done);
  });
  if (bar) bar->Finish();
  spdlog::info("wrote {} frames ({:.0f} m, {} surface points) to {} in {:.1f} s ({:.1f} frames/s)",
               summary.frames, summary.path_length_m, summary.surface_points, a.out,
               summary.seconds, summary.frames / std::max(summary.seconds, 1e-9));
  return 0;
}

}  // namespace

void AddSynthCommand(CLI::App& app) {
  auto args = std::make_shared<SynthArgs>();
  auto* sub = app.add_subcommand(
      "synth",
      "Render a driving sequence through a procedural town with exact ground truth: stereo "
      "colour and grey images, depth, network-like predicted depth, 64-beam LiDAR, poses, "
      "calibration and a dense ground-truth surface (KITTI odometry layout)");
  sub->add_option("--out", args->out, "Output folder (new, empty, or a previous synth output)")
      ->required();
  sub->add_option("--preset", args->preset,
                  "loop: a block circuit driven twice (loop closure); figure8: crosses itself; "
                  "street: long drive, no revisit; short: 100-frame smoke test; pan: standing "
                  "still, the camera turning (2000 frames)")
      ->check(CLI::IsMember({"loop", "figure8", "street", "short", "pan"}))
      ->capture_default_str();
  sub->add_option("--frames", args->frames, "Number of frames (0: the preset's default)")
      ->capture_default_str();
  sub->add_option("--seed", args->seed, "Seed of the town, the drive and all noise")
      ->capture_default_str();
  sub->add_option("--size", args->size, "Image size WxH (intrinsics scale with it)")
      ->capture_default_str();
  sub->add_flag(
      "--clean", args->clean,
      "No image noise, exposure/white-balance drift, vignetting, motion blur or LiDAR noise");
  sub->add_option("--noise", args->noise,
                  "Read-noise sigma in grey levels (0 turns image noise off)");
  sub->add_option("--blur", args->blur, "Shutter time for motion blur in ms (0 = off; default 4)");
  sub->add_flag("--no-lidar", args->no_lidar, "Do not write velodyne/ scans");
  sub->add_flag("--no-shadows", args->no_shadows, "Render without sun shadows (faster)");
  sub->footer(
      "Example:\n  hsdslam synth --out /tmp/town --preset loop --seed 7\n"
      "  hsdslam synth --out /tmp/smoke --preset short --size 620x188 --clean --no-lidar");
  sub->callback([args] { RunCommand([args] { return RunSynth(*args); }); });
}

}  // namespace hsdslam::app
