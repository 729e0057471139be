// `hsdslam info PATH [--json OUT]`: what a dataset folder holds, as the readers see it.
#include <fstream>
#include <iostream>
#include <string>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "apps/hsdslam/commands.h"
#include "io/error.h"
#include "io/sequence.h"

namespace hsdslam::app {

namespace {

struct InfoArgs {
  std::string path;
  std::string json_out;
};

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
    std::ofstream out(args.json_out);
    if (!out) throw io::IoError(args.json_out, "cannot open for writing");
    out << j.dump(2) << "\n";
    out.close();
    if (!out) throw io::IoError(args.json_out, "write failed");
  }
  return 0;
}

}  // namespace

void AddInfoCommand(CLI::App& app) {
  auto args = std::make_shared<InfoArgs>();
  auto* sub = app.add_subcommand(
      "info", "Detect a dataset's format and print its frames, resolution, intrinsics, rate, "
              "channels (right, depth, LiDAR, ground truth) and ground-truth path length");
  sub->add_option("path", args->path,
                  "Dataset folder: a KITTI odometry sequence (or a root with one sequence), a "
                  "KITTI raw drive, a TUM RGB-D folder or a 7-Scenes folder")
      ->required();
  sub->add_option("--json", args->json_out,
                  "Also write the summary as JSON (keys format, frames, width, height, fx, fy, "
                  "cx, cy, baseline, rate_hz, channels, gt_path_length_m; the last is null "
                  "without ground truth)");
  sub->footer(
      "Example:\n"
      "  hsdslam info ../shared/data/tum-rgbd/rgbd_dataset_freiburg1_xyz_first37 --json info.json");
  sub->callback([args] { RunCommand([args] { return RunInfo(*args); }); });
}

}  // namespace hsdslam::app
