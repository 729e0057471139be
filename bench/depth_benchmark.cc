// Per-frame cost of the depth sources: network inference per model, cv::dnn backend and input
// size (forward pass only, and the whole Infer with pre/post-processing at KITTI size), and
// stereo SGBM with the left-right check on a KITTI-sized pair.
//   build/bench/depth_benchmark --benchmark_repetitions=5 --benchmark_report_aggregates_only
#include <cstdlib>
#include <filesystem>
#include <string>

#include <benchmark/benchmark.h>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>

#include "depth/onnx_depth_network.h"
#include "depth/stereo_depth.h"

namespace {

std::filesystem::path Models() {
  if (const char* env = std::getenv("HSDSLAM_SHARED"); env != nullptr && *env != '\0') {
    return std::filesystem::path(env) / "models";
  }
  return std::filesystem::path(HSDSLAM_DEFAULT_SHARED_DIR) / "models";
}

const char* kModels[] = {"fastdepth-nyu.onnx", "pydnetpp-matterport.onnx"};
const char* kBackends[] = {"opencv", "default"};

cv::Mat TestImage(int h, int w) {
  cv::Mat img(h, w, CV_8UC3);
  cv::RNG rng(1);
  rng.fill(img, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(img, img, cv::Size(5, 5), 2.0);
  return img;
}

// Args: model index, backend index, input height, input width.
void BM_NetworkForward(benchmark::State& state) {
  const auto model = Models() / kModels[state.range(0)];
  if (!std::filesystem::exists(model)) {
    state.SkipWithError(("model not found: " + model.string()).c_str());
    return;
  }
  auto o = hsdslam::depth::DefaultOnnxOptions(model);
  o.backend = kBackends[state.range(1)];
  o.input_height = static_cast<int>(state.range(2));
  o.input_width = static_cast<int>(state.range(3));
  hsdslam::depth::OnnxDepthNetwork net(o);
  const cv::Mat blob = net.Preprocess(TestImage(375, 1242));
  for (auto _ : state) {
    cv::Mat out = net.Forward(blob);
    benchmark::DoNotOptimize(out.data);
  }
  state.SetLabel(std::string(kModels[state.range(0)]) + " " + o.backend + "/cpu " +
                 std::to_string(o.input_height) + "x" + std::to_string(o.input_width));
}
BENCHMARK(BM_NetworkForward)
    ->Args({0, 0, 192, 640})
    ->Args({0, 1, 192, 640})
    ->Args({1, 0, 192, 640})
    ->Args({1, 1, 192, 640})
    ->Args({0, 0, 128, 416})
    ->Args({1, 0, 128, 448})
    ->Args({0, 0, 256, 832})
    ->Args({1, 0, 256, 832})
    ->Unit(benchmark::kMillisecond)
    ->UseRealTime();

// Whole network source step at 192x640 on a 1242x375 frame: resize, normalise, forward, upsample.
void BM_NetworkInfer(benchmark::State& state) {
  const auto model = Models() / kModels[state.range(0)];
  if (!std::filesystem::exists(model)) {
    state.SkipWithError(("model not found: " + model.string()).c_str());
    return;
  }
  hsdslam::depth::OnnxDepthNetwork net(hsdslam::depth::DefaultOnnxOptions(model));
  const cv::Mat img = TestImage(375, 1242);
  for (auto _ : state) {
    auto out = net.Infer(img);
    benchmark::DoNotOptimize(out.depth.data);
  }
  state.SetLabel(std::string(kModels[state.range(0)]) + " 192x640 on 1242x375");
}
BENCHMARK(BM_NetworkInfer)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

// The shipped town network (models/, its own metadata: 96x320, metric) as the SLAM system uses
// it: the whole Infer (resize, normalise, forward, upsample) on a 620x188 (arg 0) or a 1241x376
// (arg 1) frame.
void BM_TownNetworkInfer(benchmark::State& state) {
  const auto model =
      std::filesystem::path(HSDSLAM_SOURCE_DIR) / "models" / "town-depth-96x320.onnx";
  if (!std::filesystem::exists(model)) {
    state.SkipWithError(("model not found: " + model.string()).c_str());
    return;
  }
  hsdslam::depth::OnnxDepthNetwork net(hsdslam::depth::DefaultOnnxOptions(model));
  const bool kitti = state.range(0) == 1;
  const cv::Mat img = kitti ? TestImage(376, 1241) : TestImage(188, 620);
  for (auto _ : state) {
    auto out = net.Infer(img);
    benchmark::DoNotOptimize(out.depth.data);
  }
  state.SetLabel(std::string("town-depth 96x320 on ") + (kitti ? "1241x376" : "620x188"));
}
BENCHMARK(BM_TownNetworkInfer)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

void BM_StereoSgbm(benchmark::State& state) {
  const cv::Mat left = TestImage(375, 1242);
  cv::Mat right;
  const cv::Mat shift = (cv::Mat_<double>(2, 3) << 1, 0, -20, 0, 1, 0);
  cv::warpAffine(left, right, shift, left.size());
  hsdslam::depth::StereoOptions o;
  for (auto _ : state) {
    auto r = hsdslam::depth::ComputeStereoDepth(left, right, 721.5, 0.54, o);
    benchmark::DoNotOptimize(r.depth.data);
  }
  state.SetLabel("SGBM 3-way, 128 disparities, L-R check, 1242x375");
}
BENCHMARK(BM_StereoSgbm)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
