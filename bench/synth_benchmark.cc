// Rendering speed of `hsdslam synth` at KITTI size (1241x376): colour + depth of the left camera
// (the target is >= 10 frames/s on 2 cores) and a full frame with every channel.
#include <memory>

#include <benchmark/benchmark.h>

#include "synth/synth.h"

namespace {

using hsdslam::synth::SynthOptions;
using hsdslam::synth::SynthScene;

// The town and its BVH are built before the timed loop: they are not part of the per-frame cost.
std::unique_ptr<SynthScene> MakeScene() {
  SynthOptions o;
  o.preset = hsdslam::synth::Preset::kLoop;
  return std::make_unique<SynthScene>(o);
}

void BM_ColorAndDepth(benchmark::State& state) {
  const auto owned = MakeScene();
  const SynthScene& scene = *owned;
  size_t i = 0;
  for (auto _ : state) {
    auto f = scene.RenderFrame(i, /*with_right=*/false, /*with_lidar=*/false);
    benchmark::DoNotOptimize(f.left_bgr.data);
    i = (i + 7) % scene.NumFrames();
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations()));
}
BENCHMARK(BM_ColorAndDepth)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3.0);

void BM_AllChannels(benchmark::State& state) {
  const auto owned = MakeScene();
  const SynthScene& scene = *owned;
  size_t i = 0;
  for (auto _ : state) {
    auto f = scene.RenderFrame(i, /*with_right=*/true, /*with_lidar=*/true);
    benchmark::DoNotOptimize(f.lidar.data());
    i = (i + 7) % scene.NumFrames();
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations()));
}
BENCHMARK(BM_AllChannels)->Unit(benchmark::kMillisecond)->UseRealTime()->MinTime(3.0);

}  // namespace

BENCHMARK_MAIN();
