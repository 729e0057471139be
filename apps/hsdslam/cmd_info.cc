// `hsdslam info PATH [--json OUT]`: what a dataset folder holds, as the readers see it.
#include <fmt/format.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/json_file.h"
#include "depth/depth_colormap.h"
#include "io/error.h"
#include "io/sequence.h"

namespace hsdslam::app {

namespace {

struct InfoArgs {
  std::string path;
  std::string json_out;
  std::string contact_sheet;
  size_t sheet_frames = 4;
};

// One row per chosen frame: the image beside its depth (the frame's own depth, else the reference
// depth), so that a person sees at a glance what a sequence holds and whether depth lines up.
void WriteContactSheet(const io::Sequence& seq, size_t count, const std::string& file) {
  if (seq.NumFrames() == 0) throw io::IoError(file, "the sequence has no frames to show");
  count = std::max<size_t>(1, std::min(count, seq.NumFrames()));
  constexpr int kTileWidth = 620;
  std::vector<cv::Mat> rows;
  for (size_t k = 0; k < count; ++k) {
    const size_t i = count == 1 ? 0 : k * (seq.NumFrames() - 1) / (count - 1);
    const io::Frame frame = seq.LoadFrame(i);
    cv::Mat image = frame.color;
    if (image.empty()) cv::cvtColor(frame.gray, image, cv::COLOR_GRAY2BGR);
    cv::Mat depth = frame.depth;
    if (depth.empty()) depth = seq.LoadGroundTruthDepth(i).value_or(cv::Mat());
    cv::Mat depth_image = depth.empty() ? cv::Mat(image.size(), CV_8UC3, cv::Scalar(40, 40, 40))
                                        : depth::ColorizeDepth(depth);
    if (depth_image.size() != image.size()) cv::resize(depth_image, depth_image, image.size());
    const double s = static_cast<double>(kTileWidth) / image.cols;
    const cv::Size tile(kTileWidth, std::max(1, static_cast<int>(std::lround(image.rows * s))));
    cv::resize(image, image, tile, 0, 0, cv::INTER_AREA);
    cv::resize(depth_image, depth_image, tile, 0, 0, cv::INTER_NEAREST);
    cv::putText(image, fmt::format("frame {} ({}), t = {:.2f} s", i, frame.name, frame.timestamp),
                {8, 22}, cv::FONT_HERSHEY_SIMPLEX, 0.6, cv::Scalar(0, 255, 255), 2);
    cv::putText(depth_image, depth.empty() ? "no depth" : "depth (near = bright)", {8, 22},
                cv::FONT_HERSHEY_SIMPLEX, 0.6, cv::Scalar(255, 255, 255), 2);
    cv::Mat row;
    cv::hconcat(image, depth_image, row);
    rows.push_back(row);
  }
  cv::Mat sheet;
  cv::vconcat(rows, sheet);
  if (!cv::imwrite(file, sheet)) throw io::IoError(file, "cannot write the contact sheet");
}

int RunInfo(const InfoArgs& args) {
  const std::unique_ptr<io::Sequence> seq = io::OpenSequence(args.path);
  const geometry::PinholeCamera cam = seq->Camera();
  const std::vector<io::Channel> channels = seq->Channels();
  const bool has_gt = seq->Has(io::Channel::kGroundTruth);
  const double gt_length = has_gt ? io::GroundTruthPathLength(*seq) : 0.0;

  std::string channel_list;
  for (io::Channel c : channels) {
    channel_list += (channel_list.empty() ? "" : " ") + io::ChannelName(c);
  }
  std::cout << fmt::format("format:      {}\n", seq->Format())
            << fmt::format("path:        {}\n", seq->Root().string())
            << fmt::format("frames:      {}\n", seq->NumFrames())
            << fmt::format("resolution:  {} x {}\n", cam.width(), cam.height())
            << fmt::format("intrinsics:  fx {:.3f}  fy {:.3f}  cx {:.3f}  cy {:.3f}\n", cam.fx(),
                           cam.fy(), cam.cx(), cam.cy());
  if (const geometry::Distortion& d = cam.distortion(); !d.IsZero()) {
    std::cout << fmt::format("distortion:  k1 {:.4f}  k2 {:.4f}  p1 {:.4f}  p2 {:.4f}  k3 {:.4f}\n",
                             d.k1, d.k2, d.p1, d.p2, d.k3);
  }
  if (seq->Baseline() > 0) {
    std::cout << fmt::format("baseline:    {:.4f} m\n", seq->Baseline());
  } else {
    std::cout << "baseline:    none (no right camera)\n";
  }
  std::cout << fmt::format("rate:        {:.3f} Hz\n", seq->RateHz());
  if (seq->NumFrames() > 0) {
    std::cout << fmt::format("time span:   {:.3f} s\n",
                             seq->Timestamp(seq->NumFrames() - 1) - seq->Timestamp(0));
  }
  std::cout << fmt::format("channels:    {}\n", channel_list);
  if (has_gt) {
    std::cout << fmt::format("ground-truth path length: {:.3f} m\n", gt_length);
  } else {
    std::cout << "ground-truth path length: n/a (no ground truth)\n";
  }
  if (!seq->Notes().empty()) {
    std::cout << "notes:\n";
    for (const std::string& note : seq->Notes()) std::cout << "  - " << note << "\n";
  }

  if (!args.json_out.empty()) {
    nlohmann::json j;
    j["format"] = seq->Format();
    j["frames"] = seq->NumFrames();
    j["width"] = cam.width();
    j["height"] = cam.height();
    j["fx"] = cam.fx();
    j["fy"] = cam.fy();
    j["cx"] = cam.cx();
    j["cy"] = cam.cy();
    j["baseline"] = seq->Baseline();
    j["rate_hz"] = seq->RateHz();
    j["channels"] = nlohmann::json::array();
    for (io::Channel c : channels) j["channels"].push_back(io::ChannelName(c));
    // null, not 0, when there is nothing to measure.
    j["gt_path_length_m"] = has_gt ? nlohmann::json(gt_length) : nlohmann::json(nullptr);
    WriteJsonFile(args.json_out, j);
  }
  if (!args.contact_sheet.empty()) {
    WriteContactSheet(*seq, args.sheet_frames, args.contact_sheet);
    std::cout << "contact sheet: " << args.contact_sheet << "\n";
  }
  return 0;
}

}  // namespace

void AddInfoCommand(CLI::App& app) {
  auto args = std::make_shared<InfoArgs>();
  auto* sub = app.add_subcommand(
      "info",
      "Detect a dataset's format and print its frames, resolution, intrinsics, rate, "
      "channels (right, depth, LiDAR, ground truth) and ground-truth path length");
  sub->add_option("path", args->path,
                  "Dataset folder: a KITTI odometry sequence (or a root with one sequence), a "
                  "KITTI raw drive, a TUM RGB-D folder or a 7-Scenes folder")
      ->required();
  sub->add_option("--json", args->json_out,
                  "Also write the summary as JSON (keys format, frames, width, height, fx, fy, "
                  "cx, cy, baseline, rate_hz, channels, gt_path_length_m; the last is null "
                  "without ground truth)");
  sub->add_option("--contact-sheet", args->contact_sheet,
                  "Also write a PNG of a few frames, each beside its depth");
  sub->add_option("--sheet-frames", args->sheet_frames, "Frames on the contact sheet")
      ->capture_default_str()
      ->check(CLI::Range(1, 32));
  sub->footer(
      "Example:\n"
      "  hsdslam info ../shared/data/tum-rgbd/rgbd_dataset_freiburg1_xyz_first37 --json info.json\n"
      "  hsdslam info out/demo --contact-sheet out/demo/contact_sheet.png");
  sub->callback([args] { RunCommand([args] { return RunInfo(*args); }); });
}

}  // namespace hsdslam::app
