// hsdslam depth: a metric depth map per frame of a sequence from any depth source, written as
// 16-bit PNGs (metres x 256) named like the frames' images, with colour previews and the scale
// chosen per frame.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <fstream>
#include <iostream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/depth_cli.h"
#include "apps/hsdslam/progress.h"
#include "depth/depth_colormap.h"
#include "io/depth_image.h"
#include "io/error.h"

namespace hsdslam::app {
namespace {

struct DepthArgs {
  std::string sequence;
  std::string out;
  DepthCliOptions depth;
  size_t first = 0;
  size_t count = 0;  // 0 = to the end
  bool preview = true;
  bool confidence = false;
};

int RunDepth(const DepthArgs& args) {
  const auto seq = io::OpenSequence(args.sequence);
  for (const auto& note : seq->Notes()) spdlog::info("{}", note);
  auto source = MakeDepthSourceFromCli(args.depth, *seq);
  const size_t n = seq->NumFrames();
  if (args.first >= n) {
    throw std::invalid_argument("--first " + std::to_string(args.first) + " but the sequence has " +
                                std::to_string(n) + " frames");
  }
  const size_t last = args.count == 0 ? n : std::min(n, args.first + args.count);
  const std::filesystem::path out(args.out);
  std::filesystem::create_directories(out);
  if (args.preview) std::filesystem::create_directories(out / "preview");
  if (args.confidence) std::filesystem::create_directories(out / "confidence");
  const auto scales_file = out / "scales.csv";
  std::ofstream scales(scales_file);
  if (!scales) throw io::IoError(scales_file, "cannot open for writing");
  scales << "frame,name,method,frame_scale,applied_scale,valid\n";
  spdlog::info("depth source {} on {} ({}), frames {}..{}", source->Name(), seq->Root().string(),
               seq->Format(), args.first, last - 1);

  ProgressBar bar("depth", last - args.first);
  size_t invalid = 0;
  double seconds = 0;
  for (size_t i = args.first; i < last; ++i) {
    const io::Frame frame = seq->LoadFrame(i);
    const auto t0 = std::chrono::steady_clock::now();
    const depth::DepthMap d = source->ComputeFrame(*seq, frame);
    seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    const std::string name = frame.name.empty() ? seq->FrameName(i) : frame.name;
    if (!d.valid) ++invalid;
    io::WriteDepthPng(out / (name + ".png"), d.depth, 256.0);
    if (args.preview) {
      const auto file = out / "preview" / (name + ".jpg");
      if (!cv::imwrite(file.string(), depth::ColorizeDepth(d.depth)))
        throw io::IoError(file, "cannot write");
    }
    if (args.confidence && !d.confidence.empty()) {
      cv::Mat c8;
      d.confidence.convertTo(c8, CV_8U, 255.0);
      const auto file = out / "confidence" / (name + ".png");
      if (!cv::imwrite(file.string(), c8)) throw io::IoError(file, "cannot write");
    }
    scales << i << "," << name << ",";
    if (d.scale) {
      scales << d.scale->method << ","
             << (d.scale->frame_scale ? fmt::format("{:.6f}", *d.scale->frame_scale) : "") << ","
             << (d.scale->known ? fmt::format("{:.6f}", d.scale->applied) : std::string());
    } else {
      scales << "none,,1";
    }
    scales << "," << (d.valid ? 1 : 0) << "\n";
    bar.Update(i - args.first + 1);
  }
  bar.Finish();
  if (!scales) throw io::IoError(scales_file, "write failed");
  const size_t done = last - args.first;
  std::cout << "wrote " << done << " depth maps to " << out.string() << " ("
            << fmt::format("{:.1f}", 1000.0 * seconds / static_cast<double>(done))
            << " ms/frame for the source";
  if (invalid > 0) std::cout << "; " << invalid << " frame(s) without depth, written as 0";
  std::cout << ")\n";
  return 0;
}

}  // namespace

void AddDepthCommand(CLI::App& app) {
  auto args = std::make_shared<DepthArgs>();
  auto* sub =
      app.add_subcommand("depth", "Compute a metric depth map per frame from a depth source");
  sub->add_option("SEQUENCE", args->sequence, "Dataset folder (KITTI, TUM RGB-D, 7-Scenes, ...)")
      ->required();
  sub->add_option("--out", args->out,
                  "Output folder: NAME.png (metres x 256), preview/, scales.csv")
      ->required();
  sub->add_option("--first", args->first, "First frame index")->capture_default_str();
  sub->add_option("--count", args->count, "Number of frames (0 = to the end)")
      ->capture_default_str();
  sub->add_flag("!--no-preview", args->preview, "Do not write preview/NAME.jpg");
  sub->add_flag("--confidence", args->confidence,
                "Also write confidence/NAME.png (8-bit) where the source has one (stereo)");
  AddDepthOptions(*sub, args->depth);
  sub->footer(
      "Example:\n"
      "  hsdslam depth ../shared/data/kitti-raw/2011_09_26/2011_09_26_drive_0001_sync \\\n"
      "    --depth network --model ../shared/models/fastdepth-nyu.onnx --scale lidar --out d/\n"
      "  hsdslam depth SEQ --depth stereo --out stereo_depth/");
  sub->callback([args] { RunCommand([args] { return RunDepth(*args); }); });
}

}  // namespace hsdslam::app
