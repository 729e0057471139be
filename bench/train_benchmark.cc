// Cost of train-depth's network: cv::dnn inference of its ONNX export (the same graph whatever the
// weights, so a freshly initialised network is exported) at the input sizes the SLAM system uses,
// and one training step (batch 4, known poses, photometric + smoothness) at the same sizes.
//   build/bench/train_benchmark --benchmark_repetitions=3 --benchmark_report_aggregates_only
#include <benchmark/benchmark.h>

#include <filesystem>
#include <opencv2/core.hpp>
#include <string>

#include "depth/onnx_depth_network.h"
#include "train/onnx_export.h"
#include "train/trainer.h"

namespace {

namespace fs = std::filesystem;

// Args: input height, input width.
void BM_ExportedNetworkForward(benchmark::State& state) {
  const int h = static_cast<int>(state.range(0)), w = static_cast<int>(state.range(1));
  torch::manual_seed(1);
  hsdslam::train::DepthNet net;
  hsdslam::train::ExportOptions e;
  e.height = h;
  e.width = w;
  const fs::path file = fs::temp_directory_path() / ("hsdslam_bench_depth_" + std::to_string(h) +
                                                     "x" + std::to_string(w) + ".onnx");
  hsdslam::train::ExportDepthNetOnnx(net, e, file);
  hsdslam::depth::OnnxDepthNetwork onnx(hsdslam::depth::DefaultOnnxOptions(file));
  cv::Mat image(h, w, CV_8UC3);
  cv::randu(image, 0, 255);
  const cv::Mat blob = onnx.Preprocess(image);
  for (auto _ : state) benchmark::DoNotOptimize(onnx.Forward(blob));
  fs::remove(file);
}
BENCHMARK(BM_ExportedNetworkForward)
    ->Args({96, 320})
    ->Args({192, 640})
    ->Unit(benchmark::kMillisecond);

// Args: input height, input width; a synthetic sequence of 9 frames (textured, moving camera).
void BM_TrainingStep(benchmark::State& state) {
  const int h = static_cast<int>(state.range(0)), w = static_cast<int>(state.range(1));
  hsdslam::train::SequenceFrames s;
  s.root = "bench";
  s.K << 0.6 * w, 0, w / 2.0, 0, 0.6 * w, h / 2.0, 0, 0, 1;
  for (int k = 0; k < 9; ++k) {
    cv::Mat img(h, w, CV_8UC3);
    cv::randu(img, 0, 255);
    s.images.push_back(img);
    s.T_world_cam.emplace_back(hsdslam::geometry::SO3(), hsdslam::geometry::Vec3(0, 0, 0.5 * k));
  }
  hsdslam::train::TripletData data;
  hsdslam::train::AddSequence(data, s);
  hsdslam::train::TrainOptions o;
  o.height = h;
  o.width = w;
  o.epochs = 1000;
  hsdslam::train::Trainer trainer(o, data);
  for (auto _ : state) benchmark::DoNotOptimize(trainer.Step());
}
BENCHMARK(BM_TrainingStep)->Args({96, 320})->Args({192, 640})->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
