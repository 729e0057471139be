#include "apps/hsdslam/depth_cli.h"

#include <stdexcept>

#include "io/error.h"

namespace hsdslam::app {

void AddDepthOptions(CLI::App& sub, DepthCliOptions& o) {
  const std::string g = "Depth";
  o.given = [&sub](const std::string& flag) { return sub.count(flag) > 0; };
  sub.add_option("--depth", o.source,
                 "Depth source: network, stereo, sensor, lidar, gt, predicted, file")
      ->check(CLI::IsMember(depth::DepthSourceNames()))
      ->capture_default_str()
      ->group(g);
  sub.add_option("--model", o.model, "ONNX depth model (--depth network)")->group(g);
  sub.add_option("--depth-dir", o.depth_dir,
                 "Folder of depth maps named like the frames (--depth file; overrides the "
                 "predicted_depth/ folder for --depth predicted)")
      ->group(g);
  sub.add_option("--scale", o.scale,
                 "Scale recovery: lidar, ground, sparse or none (default: ground for the network "
                 "when the camera height is known, else none)")
      ->check(CLI::IsMember({"lidar", "ground", "sparse", "none"}))
      ->group(g);
  sub.add_option("--scale-window", o.scale_window,
                 "Median of the last N frame scales (1 = per frame; a metric network's --scale "
                 "ground defaults to 20)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str()
      ->group(g);
  sub.add_option("--scale-ref", o.scale_reference,
                 "Metric points for --scale sparse: lidar or stereo (default: lidar if present)")
      ->check(CLI::IsMember({"lidar", "stereo"}))
      ->group(g);
  sub.add_option("--lidar-fit", o.lidar_fit,
                 "--scale lidar fit: ls = sum(d*dL)/sum(d^2); relative = least relative error")
      ->check(CLI::IsMember({"ls", "relative"}))
      ->capture_default_str()
      ->group(g);
  sub.add_option("--camera-height", o.camera_height,
                 "Camera height above the road in metres for --scale ground (default: the "
                 "dataset's, KITTI 1.65)")
      ->group(g);
  sub.add_option("--ground-normal", o.ground_normal,
                 "--scale ground: fit the plane's normal (RANSAC, within 15 deg of up) or take it "
                 "as the camera's up axis (level: robust to smooth depth errors, level camera)")
      ->check(CLI::IsMember({"fit", "level"}))
      ->capture_default_str()
      ->group(g);
  sub.add_option("--input-size", o.input_size, "Network input H W")
      ->expected(2)
      ->capture_default_str()
      ->group(g);
  sub.add_option("--size-multiple", o.size_multiple,
                 "H and W must be multiples of this (default: 32 fastdepth, 64 pydnet, else 1)")
      ->group(g);
  sub.add_option("--resize", o.resize, "Network input policy: stretch, center-crop, bottom-crop")
      ->check(CLI::IsMember({"stretch", "center-crop", "bottom-crop"}))
      ->capture_default_str()
      ->group(g);
  sub.add_option("--channels", o.channels, "Network channel order: rgb or bgr")
      ->check(CLI::IsMember({"rgb", "bgr"}))
      ->capture_default_str()
      ->group(g);
  sub.add_option("--output-kind", o.output_kind,
                 "Network output: depth, inverse-depth or disparity (needs --net-baseline)")
      ->check(CLI::IsMember({"depth", "inverse-depth", "disparity"}))
      ->capture_default_str()
      ->group(g);
  sub.add_option("--mean", o.mean, "Per-channel mean after --pixel-scale (3 values)")
      ->expected(3)
      ->group(g);
  sub.add_option("--std", o.stddev, "Per-channel std (3 values)")->expected(3)->group(g);
  sub.add_option("--pixel-scale", o.pixel_scale, "Factor from 8-bit pixels to network input")
      ->capture_default_str()
      ->group(g);
  sub.add_option("--net-baseline", o.net_baseline, "Baseline in metres for disparity output")
      ->group(g);
  sub.add_option("--output-index", o.output_index, "Which network output to use")->group(g);
  sub.add_option("--min-depth", o.min_depth, "Network depths below this are invalid")->group(g);
  sub.add_option("--max-depth", o.max_depth, "Network depths above this are invalid (0: none)")
      ->group(g);
  sub.add_option("--dnn-backend", o.backend, "cv::dnn backend: opencv or default")
      ->capture_default_str()
      ->group(g);
  sub.add_option("--dnn-target", o.target, "cv::dnn target: cpu, opencl or opencl-fp16")
      ->capture_default_str()
      ->group(g);
  sub.add_option("--png-scale", o.png_scale, "16-bit PNG value per metre of --depth-dir maps")
      ->capture_default_str()
      ->group(g);
  sub.add_option("--depth-sigma", o.relative_sigma,
                 "Relative noise k of network/predicted/file depth (sigma = k x depth), read by "
                 "the dense fusion and tracking")
      ->capture_default_str()
      ->group(g);
  sub.add_option("--num-disparities", o.num_disparities, "Stereo SGBM disparity range")
      ->capture_default_str()
      ->group(g);
  sub.add_option("--block-size", o.block_size, "Stereo SGBM block size (odd)")
      ->capture_default_str()
      ->group(g);
}

depth::DepthSourceOptions ResolveDepthOptions(const DepthCliOptions& o, const io::Sequence& seq) {
  depth::DepthSourceOptions d;
  d.source = o.source;
  d.depth_dir = o.depth_dir;
  d.png_scale = o.png_scale;
  d.relative_sigma = o.relative_sigma;
  const auto given = [&o](const char* flag) { return !o.given || o.given(flag); };
  if (o.source == "network") {
    if (o.model.empty()) throw std::invalid_argument("--depth network needs --model FILE.onnx");
    // The model's own metadata (DefaultOnnxOptions) gives way only to flags on the command line.
    d.network = depth::DefaultOnnxOptions(o.model);
    if (o.size_multiple > 0) d.network.size_multiple = o.size_multiple;
    if (o.input_size.size() != 2) throw std::invalid_argument("--input-size takes H W");
    if (given("--input-size")) {
      d.network.input_height = o.input_size[0];
      d.network.input_width = o.input_size[1];
    }
    if (given("--resize")) d.network.resize = depth::ParseResizePolicy(o.resize);
    if (given("--channels")) d.network.channels = depth::ParseChannelOrder(o.channels);
    if (given("--output-kind")) d.network.output = depth::ParseOutputKind(o.output_kind);
    if (o.mean.size() != 3 || o.stddev.size() != 3) {
      throw std::invalid_argument("--mean and --std take 3 values each");
    }
    for (int c = 0; c < 3; ++c) {
      if (given("--mean")) d.network.mean[c] = o.mean[c];
      if (given("--std")) d.network.stddev[c] = o.stddev[c];
    }
    if (given("--pixel-scale")) d.network.pixel_scale = o.pixel_scale;
    d.network.baseline = o.net_baseline;
    d.network.output_index = o.output_index;
    if (given("--min-depth")) d.network.min_depth = o.min_depth;
    if (given("--max-depth")) d.network.max_depth = o.max_depth;
    d.network.backend = o.backend;
    d.network.target = o.target;
  }
  d.stereo.num_disparities = o.num_disparities;
  d.stereo.block_size = o.block_size;

  std::string scale = o.scale;
  const double height = o.camera_height > 0 ? o.camera_height : seq.CameraHeight().value_or(0.0);
  // A model whose metadata says its depth is metric needs no scale recovery.
  const bool metric_net = o.source == "network" && d.network.metric;
  if (scale.empty())
    scale = (o.source == "network" && height > 0 && !metric_net) ? "ground" : "none";
  d.scale.method = depth::ParseScaleMethod(scale);
  d.scale.window = o.scale_window;
  // A metric network's scale is already about right: the ground plane only corrects it slowly,
  // as the median of 20 frames' fits (one frame's fit is noisier than the network's own scale;
  // 20 chosen among 1 / 20 / 50 / 1000 on a training render, docs/BENCHMARKS.md).
  if (metric_net && d.scale.method == depth::ScaleMethod::kGround && !given("--scale-window")) {
    d.scale.window = kMetricNetworkGroundWindow;
  }
  d.scale.camera_height = height;
  d.scale.ground.fixed_normal = o.ground_normal == "level";
  d.scale.lidar_fit =
      o.lidar_fit == "relative" ? depth::LidarFit::kRelative : depth::LidarFit::kLeastSquares;
  d.scale_reference = o.scale_reference;
  if (d.scale.method == depth::ScaleMethod::kSparse && d.scale_reference.empty()) {
    d.scale_reference = seq.Has(io::Channel::kLidar) ? "lidar" : "stereo";
  }
  return d;
}

std::unique_ptr<depth::DepthSource> MakeDepthSourceFromCli(const DepthCliOptions& options,
                                                           const io::Sequence& seq) {
  auto source = depth::MakeDepthSource(ResolveDepthOptions(options, seq));
  source->CheckSequence(seq);
  return source;
}

}  // namespace hsdslam::app
