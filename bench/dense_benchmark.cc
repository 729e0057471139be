// Per-stage timings of the dense module on a rendered box room (640x480 and 1241x376):
// preprocessing, prediction, tracking, fusion, and the whole per-frame pipeline, also with 5
// million surfels in the map that are inside the view frustum but hidden behind the room's far
// wall (the block index and the occlusion culling at work), and on real 7-Scenes frames. Wall
// time ("Time") and the CPU time of the whole process, all threads ("CPU"): the machine is shared.
#include <benchmark/benchmark.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <memory>
#include <utility>

#include "dense/dense_slam.h"
#include "dense/test_scene.h"
#include "io/sequence.h"

namespace hsdslam::dense {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

const geometry::PinholeCamera kVga(640, 480, 525, 525, 319.5, 239.5);
const geometry::PinholeCamera kKitti(1241, 376, 718.856, 718.856, 607.1928, 185.2157);

const geometry::PinholeCamera& Camera(int which) { return which == 0 ? kVga : kKitti; }

SE3 Pose(int k) { return SE3(SO3::Exp(Vec3(0.003 * k, 0.01 * k, 0)), Vec3(0.01 * k, 0, 0.01 * k)); }

constexpr size_t kHiddenSurfels = 5'000'000;

// Sheets of stable, active surfels (1 cm apart, facing the camera) behind the room's far wall
// (z = 4 m): each spans the view frustum of Pose(0) at its depth, so all are in view, and all are
// occluded by the wall. They start at z = 5 m, outside the wall's 1 m blocks (surfels that share
// a block with their occluder are culled only against the waves drawn before that block).
void AddHiddenSheets(const geometry::PinholeCamera& cam, size_t count, SurfelMap* map) {
  const float spacing = 0.01f;
  const float half_w = static_cast<float>(0.5 * cam.width() / cam.fx());
  const float half_h = static_cast<float>(0.5 * cam.height() / cam.fy());
  size_t added = 0;
  for (float z = 5.0f; added < count; z += 0.25f) {
    const int nx = static_cast<int>(2.0f * half_w * z / spacing);
    const int ny = static_cast<int>(2.0f * half_h * z / spacing);
    for (int iy = 0; iy < ny && added < count; ++iy) {
      for (int ix = 0; ix < nx && added < count; ++ix) {
        Surfel s;
        s.position = Eigen::Vector3f(-half_w * z + spacing * static_cast<float>(ix),
                                     -half_h * z + spacing * static_cast<float>(iy), z);
        s.normal = Eigen::Vector3f(0, 0, -1);
        s.radius = 0.75f * spacing;
        s.confidence = 20.0f;
        s.color = {128, 128, 128};
        s.t = s.t0 = 4;
        map->Add(s);
        ++added;
      }
    }
  }
}

struct Scene {
  const geometry::PinholeCamera& cam;
  testing::BoxRoom room;
  SurfelMap map;
  InputFrame next;  // frame 5, to be tracked and fused
  ModelPrediction model;
  std::vector<std::pair<cv::Mat, cv::Mat>> frames;  // (bgr, depth) of frames 5..

  Scene(int which, size_t hidden) : cam(Camera(which)) {
    for (int k = 0; k < 5; ++k) {
      cv::Mat depth, bgr;
      room.Render(cam, Pose(k), &depth, &bgr);
      const InputFrame f = Preprocess(bgr, depth, cam, {});
      Fuse(map, f, Predict(map, cam, Pose(k), k, {}), cam, Pose(k), k, {});
    }
    if (hidden > 0) {
      // A mature map: the room observed long enough to be stable, like the hidden sheets (else
      // the stable-only tracking model would show just the sheets).
      SurfelMap mature;
      map.ForEach([&](const Surfel& s) {
        Surfel m = s;
        m.confidence += mature.options().c_stable;
        mature.Add(m);
      });
      map = std::move(mature);
      AddHiddenSheets(cam, hidden, &map);
    }
    for (int k = 5; k < 25; ++k) {
      cv::Mat depth, bgr;
      room.Render(cam, Pose(k), &depth, &bgr);
      frames.emplace_back(bgr, depth);
    }
    next = Preprocess(frames[0].first, frames[0].second, cam, {});
    model = Predict(map, cam, Pose(4), 5, {});
  }
};

// Scenes are expensive (5 M surfels); built once per (camera, hidden count).
const Scene& GetScene(int which, size_t hidden) {
  static std::map<std::pair<int, size_t>, std::unique_ptr<Scene>> scenes;
  auto& s = scenes[{which, hidden}];
  if (!s) s = std::make_unique<Scene>(which, hidden);
  return *s;
}

size_t Hidden(const benchmark::State& state) { return state.range(1) != 0 ? kHiddenSurfels : 0; }

void BM_Preprocess(benchmark::State& state) {
  const Scene& scene = GetScene(static_cast<int>(state.range(0)), 0);
  for (auto _ : state) {
    benchmark::DoNotOptimize(
        Preprocess(scene.frames[0].first, scene.frames[0].second, scene.cam, {}));
  }
}
BENCHMARK(BM_Preprocess)
    ->ArgNames({"kitti"})
    ->Arg(0)
    ->Arg(1)
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

void BM_Predict(benchmark::State& state) {
  const Scene& scene = GetScene(static_cast<int>(state.range(0)), Hidden(state));
  size_t splatted = 0, occluded = 0;
  Predictor predictor;  // buffers reused across calls, as DenseSlam can do frame to frame
  ModelPrediction p;
  for (auto _ : state) {
    predictor.Predict(scene.map, scene.cam, Pose(4), 5, {}, &p);
    splatted = p.surfels_visited;
    occluded = p.blocks_occluded;
  }
  state.counters["surfels"] = static_cast<double>(scene.map.size());
  state.counters["splatted"] = static_cast<double>(splatted);
  state.counters["blocks_hidden"] = static_cast<double>(occluded);
}
BENCHMARK(BM_Predict)
    ->ArgNames({"kitti", "hidden5M"})
    ->ArgsProduct({{0, 1}, {0, 1}})
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

void BM_Track(benchmark::State& state) {
  const Scene& scene = GetScene(static_cast<int>(state.range(0)), 0);
  const FrameToModelTracker tracker;
  int iterations = 0;
  for (auto _ : state) {
    const TrackingResult r = tracker.Track(scene.next, scene.model, Pose(4), Pose(4), scene.cam);
    iterations = r.iterations;
  }
  state.counters["gn_steps"] = iterations;
}
BENCHMARK(BM_Track)
    ->ArgNames({"kitti"})
    ->Arg(0)
    ->Arg(1)
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

void BM_Fuse(benchmark::State& state) {
  const Scene& scene = GetScene(static_cast<int>(state.range(0)), 0);
  const ModelPrediction index = Predict(scene.map, scene.cam, Pose(5), 5, {});
  for (auto _ : state) {
    state.PauseTiming();
    SurfelMap map = scene.map;
    state.ResumeTiming();
    Fuse(map, scene.next, index, scene.cam, Pose(5), 5, {});
  }
  state.counters["surfels"] = static_cast<double>(scene.map.size());
}
BENCHMARK(BM_Fuse)
    ->ArgNames({"kitti"})
    ->Arg(0)
    ->Arg(1)
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

// The whole per-frame pipeline of DenseSlam::Process on consecutive frames of the room:
// preprocess, track against the last prediction, index map at the tracked pose, fuse, then the
// tracking prediction for the next frame (stable surfels, or all active ones while the stable
// ones cover less than half of the image: the DenseSlam default).
void BM_Frame(benchmark::State& state) {
  const Scene& scene = GetScene(static_cast<int>(state.range(0)), Hidden(state));
  SurfelMap map = scene.map;  // copied once; frames then update it in turn
  const FrameToModelTracker tracker;
  SE3 T_last = Pose(4);
  ModelPrediction last = scene.model, index;
  Predictor predictor;
  size_t k = 0;
  int failed = 0;
  double ms_track = 0, ms_predict = 0, ms_fuse = 0, ms_pre = 0;
  auto ms = [](auto t0) {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  };
  for (auto _ : state) {
    const int now = 5 + static_cast<int>(k);
    const auto& [bgr, depth] = scene.frames[k];
    auto t0 = std::chrono::steady_clock::now();
    const InputFrame f = Preprocess(bgr, depth, scene.cam, {});
    ms_pre += ms(t0);
    t0 = std::chrono::steady_clock::now();
    const TrackingResult r = tracker.Track(f, last, T_last, T_last, scene.cam);
    ms_track += ms(t0);
    if (!r.ok) ++failed;
    t0 = std::chrono::steady_clock::now();
    predictor.Predict(map, scene.cam, r.T_world_cam, now, {}, &index);
    ms_predict += ms(t0);
    t0 = std::chrono::steady_clock::now();
    Fuse(map, f, index, scene.cam, r.T_world_cam, now, {});
    ms_fuse += ms(t0);
    t0 = std::chrono::steady_clock::now();
    PredictionOptions po;
    po.min_confidence = map.options().c_stable;
    predictor.Predict(map, scene.cam, r.T_world_cam, now, po, &last);
    if (2 * last.ValidPixels() < static_cast<size_t>(scene.cam.width() * scene.cam.height())) {
      predictor.Predict(map, scene.cam, r.T_world_cam, now, {}, &last);
    }
    ms_predict += ms(t0);
    T_last = r.T_world_cam;
    k = (k + 1) % scene.frames.size();
    if (k == 0) {  // start the loop of frames again from a fresh map (keeps the poses valid)
      state.PauseTiming();
      map = scene.map;
      T_last = Pose(4);
      last = scene.model;
      state.ResumeTiming();
    }
  }
  const double n = static_cast<double>(state.iterations());
  state.counters["surfels"] = static_cast<double>(map.size());
  state.counters["failed"] = failed;
  state.counters["ms_pre"] = ms_pre / n;
  state.counters["ms_track"] = ms_track / n;
  state.counters["ms_predict"] = ms_predict / n;
  state.counters["ms_fuse"] = ms_fuse / n;
}
BENCHMARK(BM_Frame)
    ->ArgNames({"kitti", "hidden5M"})
    ->ArgsProduct({{0, 1}, {0, 1}})
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

// The same pipeline on real 7-Scenes frames (sensor depth, 640x480): frames 0-29 build the map
// untimed, then frames 30-59 are timed one per iteration (HSDSLAM_SHARED overrides ../shared).
void BM_FrameSevenScenes(benchmark::State& state) {
  const char* env = std::getenv("HSDSLAM_SHARED");
  const std::filesystem::path root =
      std::filesystem::path(env != nullptr && *env != '\0' ? env : "../shared") / "data/7scenes";
  if (!std::filesystem::exists(root)) {
    state.SkipWithError(("no 7-Scenes data at " + root.string()).c_str());
    return;
  }
  const auto seq = io::OpenSequence(root);
  const geometry::PinholeCamera cam = seq->Camera();
  constexpr int kWarmup = 30, kTimed = 30;
  std::vector<io::Frame> frames;
  for (int i = 0; i < kWarmup + kTimed; ++i) frames.push_back(seq->LoadFrame(i));
  SurfelMap map;
  const FrameToModelTracker tracker;
  Predictor predictor;
  ModelPrediction last, index;
  SE3 T_last;
  int gn_steps = 0, failed = 0;
  double ms_track = 0, ms_predict = 0, ms_fuse = 0, ms_pre = 0;
  auto ms = [](auto t0) {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  };
  // One DenseSlam-like step; `timed` adds the stage times.
  auto step = [&](int i, bool timed) {
    auto t0 = std::chrono::steady_clock::now();
    const InputFrame f = Preprocess(frames[i].color, frames[i].depth, cam, {});
    if (timed) ms_pre += ms(t0);
    SE3 T = T_last;
    if (map.size() > 0) {
      t0 = std::chrono::steady_clock::now();
      const TrackingResult r = tracker.Track(f, last, T_last, T_last, cam);
      if (timed) ms_track += ms(t0);
      if (timed) gn_steps += r.iterations;
      if (!r.ok) {
        failed += timed;
        return;
      }
      T = r.T_world_cam;
    }
    t0 = std::chrono::steady_clock::now();
    predictor.Predict(map, cam, T, i, {}, &index);
    if (timed) ms_predict += ms(t0);
    t0 = std::chrono::steady_clock::now();
    Fuse(map, f, index, cam, T, i, {});
    if (timed) ms_fuse += ms(t0);
    t0 = std::chrono::steady_clock::now();
    PredictionOptions po;
    po.min_confidence = map.options().c_stable;
    predictor.Predict(map, cam, T, i, po, &last);
    if (2 * last.ValidPixels() < static_cast<size_t>(cam.width() * cam.height())) {
      predictor.Predict(map, cam, T, i, {}, &last);
    }
    if (timed) ms_predict += ms(t0);
    T_last = T;
  };
  for (int i = 0; i < kWarmup; ++i) step(i, false);
  int i = kWarmup;
  for (auto _ : state) step(i++, true);
  const double n = static_cast<double>(state.iterations());
  state.counters["surfels"] = static_cast<double>(map.size());
  state.counters["failed"] = failed;
  state.counters["gn_steps"] = gn_steps / n;
  state.counters["ms_pre"] = ms_pre / n;
  state.counters["ms_track"] = ms_track / n;
  state.counters["ms_predict"] = ms_predict / n;
  state.counters["ms_fuse"] = ms_fuse / n;
}
BENCHMARK(BM_FrameSevenScenes)
    ->Iterations(30)
    ->Unit(benchmark::kMillisecond)
    ->MeasureProcessCPUTime()
    ->UseRealTime();

}  // namespace
}  // namespace hsdslam::dense

BENCHMARK_MAIN();
