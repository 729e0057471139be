// Per-stage timings of the dense module on a rendered 640x480 box room: prediction, tracking,
// fusion, and prediction with millions of surfels outside the view (the spatial index at work).
#include <benchmark/benchmark.h>

#include "dense/dense_slam.h"
#include "dense/test_scene.h"

namespace hsdslam::dense {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

const geometry::PinholeCamera kCam(640, 480, 525, 525, 319.5, 239.5);

SE3 Pose(int k) { return SE3(SO3::Exp(Vec3(0.003 * k, 0.01 * k, 0)), Vec3(0.01 * k, 0, 0.01 * k)); }

struct Scene {
  testing::BoxRoom room;
  SurfelMap map;
  InputFrame next;  // frame 5, to be tracked and fused
  ModelPrediction model;

  explicit Scene(size_t far_surfels = 0) {
    for (int k = 0; k < 5; ++k) {
      cv::Mat depth, bgr;
      room.Render(kCam, Pose(k), &depth, &bgr);
      const InputFrame f = Preprocess(bgr, depth, kCam, {});
      Fuse(map, f, Predict(map, kCam, Pose(k), k, {}), kCam, Pose(k), k, {});
    }
    // Surfels far outside the view frustum (a "rest of the map"); must not cost per frame.
    for (size_t i = 0; i < far_surfels; ++i) {
      Surfel s;
      s.position = Eigen::Vector3f(100.0f + 0.01f * static_cast<float>(i % 1000),
                                   0.01f * static_cast<float>((i / 1000) % 1000),
                                   0.01f * static_cast<float>(i / 1000000));
      s.radius = 0.01f;
      s.confidence = 20.0f;
      s.t = s.t0 = 4;
      map.Add(s);
    }
    cv::Mat depth, bgr;
    room.Render(kCam, Pose(5), &depth, &bgr);
    next = Preprocess(bgr, depth, kCam, {});
    model = Predict(map, kCam, Pose(4), 5, {});
  }
};

void BM_Preprocess(benchmark::State& state) {
  testing::BoxRoom room;
  cv::Mat depth, bgr;
  room.Render(kCam, Pose(0), &depth, &bgr);
  for (auto _ : state) benchmark::DoNotOptimize(Preprocess(bgr, depth, kCam, {}));
}
BENCHMARK(BM_Preprocess)->Unit(benchmark::kMillisecond);

void BM_Predict(benchmark::State& state) {
  static const Scene scene(static_cast<size_t>(state.range(0)));
  for (auto _ : state) {
    benchmark::DoNotOptimize(Predict(scene.map, kCam, Pose(4), 5, {}));
  }
  state.counters["surfels"] = static_cast<double>(scene.map.size());
}
BENCHMARK(BM_Predict)->Arg(0)->Unit(benchmark::kMillisecond);

void BM_PredictLargeMap(benchmark::State& state) {
  static const Scene scene(5'000'000);
  for (auto _ : state) {
    benchmark::DoNotOptimize(Predict(scene.map, kCam, Pose(4), 5, {}));
  }
  state.counters["surfels"] = static_cast<double>(scene.map.size());
}
BENCHMARK(BM_PredictLargeMap)->Unit(benchmark::kMillisecond);

void BM_Track(benchmark::State& state) {
  static const Scene scene;
  const FrameToModelTracker tracker;
  for (auto _ : state) {
    benchmark::DoNotOptimize(tracker.Track(scene.next, scene.model, Pose(4), Pose(4), kCam));
  }
}
BENCHMARK(BM_Track)->Unit(benchmark::kMillisecond);

void BM_Fuse(benchmark::State& state) {
  static const Scene scene;
  const ModelPrediction index = Predict(scene.map, kCam, Pose(5), 5, {});
  for (auto _ : state) {
    state.PauseTiming();
    SurfelMap map = scene.map;
    state.ResumeTiming();
    Fuse(map, scene.next, index, kCam, Pose(5), 5, {});
  }
  state.counters["surfels"] = static_cast<double>(scene.map.size());
}
BENCHMARK(BM_Fuse)->Unit(benchmark::kMillisecond);

}  // namespace
}  // namespace hsdslam::dense

BENCHMARK_MAIN();
