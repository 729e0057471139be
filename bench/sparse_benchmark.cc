// Sparse tracking stages: motion-only BA, local BA (synthetic, fixed sizes) and tracking plus
// local mapping end to end on the real TUM fr1/xyz frames (extraction included).
#include <cstdlib>
#include <filesystem>
#include <map>
#include <random>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>

#include "io/sequence.h"
#include "sparse/optimizer.h"
#include "sparse/sparse_slam.h"
#include "sparse/test_scene.h"

namespace {

namespace fs = std::filesystem;
namespace sp = hsdslam::sparse;
using hsdslam::geometry::SE3;
using hsdslam::geometry::SO3;

fs::path SharedData(const std::string& relative) {
  const char* env = std::getenv("HSDSLAM_SHARED");
  const fs::path root = (env != nullptr && *env != '\0') ? fs::path(env)
                                                         : fs::path(HSDSLAM_DEFAULT_SHARED_DIR);
  return root / "data" / relative;
}

void BM_OptimizePose(benchmark::State& state) {
  const auto calib = sp::testing::TestCalibration();
  const auto scene = sp::testing::RandomScene(static_cast<size_t>(state.range(0)), 8);
  const SE3 truth(SO3::Exp(Eigen::Vector3d(0.1, -0.2, 0.05)), Eigen::Vector3d(0.3, -0.1, 0.2));
  std::vector<int> point_of;
  sp::Frame f(sp::testing::ObserveScene(scene, truth, calib, 0.5, true, 3, &point_of), 0, 0);
  for (size_t i = 0; i < f.N(); ++i) {
    f.map_points[i] = std::make_shared<sp::MapPoint>(i, scene.points[point_of[i]], 0);
  }
  const SE3 start = SE3(SO3::Exp(Eigen::Vector3d(0.01, 0, 0)), Eigen::Vector3d(0.03, 0, 0)) * truth;
  for (auto _ : state) {
    f.T_cam_world = start;
    benchmark::DoNotOptimize(sp::OptimizePose(f));
  }
  state.counters["matches"] = static_cast<double>(f.N());
}
BENCHMARK(BM_OptimizePose)->Arg(300)->Arg(1000)->Unit(benchmark::kMillisecond);

// Local BA over `range(0)` keyframes sharing a scene of 1500 points.
void BM_LocalBundleAdjustment(benchmark::State& state) {
  const auto calib = sp::testing::TestCalibration();
  const auto scene = sp::testing::RandomScene(1500, 17);
  const int num_kfs = static_cast<int>(state.range(0));
  size_t observations = 0;
  for (auto _ : state) {
    state.PauseTiming();
    sp::Map map;
    std::vector<std::shared_ptr<sp::KeyFrame>> kfs;
    std::map<int, std::shared_ptr<sp::MapPoint>> points;
    std::mt19937 rng(9);
    std::normal_distribution<double> n01(0.0, 1.0);
    for (int k = 0; k < num_kfs; ++k) {
      const SE3 T(SO3::Exp(Eigen::Vector3d(0, 0.01 * k, 0)), Eigen::Vector3d(-0.1 * k, 0, 0));
      std::vector<int> point_of;
      sp::Frame frame(sp::testing::ObserveScene(scene, T, calib, 0.5, true, k, &point_of), k, k);
      frame.T_cam_world =
          k == 0 ? T : SE3(SO3(), 0.01 * Eigen::Vector3d(n01(rng), n01(rng), n01(rng))) * T;
      auto kf = std::make_shared<sp::KeyFrame>(map.NewKeyFrameId(), frame);
      map.AddKeyFrame(kf);
      for (size_t i = 0; i < point_of.size(); ++i) {
        auto& mp = points[point_of[i]];
        if (!mp) {
          mp = std::make_shared<sp::MapPoint>(map.NewMapPointId(), scene.points[point_of[i]],
                                              kf->id());
          map.AddMapPoint(mp);
        }
        map.AddObservation(mp, kf, static_cast<int>(i));
      }
      kfs.push_back(kf);
    }
    for (auto& [i, mp] : points) map.UpdateNormalAndDepth(*mp);
    for (const auto& kf : kfs) map.UpdateConnections(kf);
    state.ResumeTiming();
    const sp::LocalBAStats s = sp::LocalBundleAdjustment(kfs.back(), map, nullptr);
    observations = static_cast<size_t>(s.observations);
  }
  state.counters["observations"] = static_cast<double>(observations);
}
BENCHMARK(BM_LocalBundleAdjustment)->Arg(5)->Arg(10)->Arg(30)->Unit(benchmark::kMillisecond);

// Frames per second of the whole front end on TUM fr1/xyz (37 frames, decoded beforehand).
void BM_TrackTum(benchmark::State& state) {
  const fs::path path = SharedData("tum-rgbd/rgbd_dataset_freiburg1_xyz_first37");
  if (!fs::exists(path)) {
    state.SkipWithError(("missing " + path.string()).c_str());
    return;
  }
  const auto seq = hsdslam::io::OpenSequence(path);
  std::vector<hsdslam::io::Frame> frames;
  for (size_t i = 0; i < seq->NumFrames(); ++i) frames.push_back(seq->LoadFrame(i));
  sp::SparseSlamOptions o;
  o.deterministic = state.range(0) != 0;  // 0: free-running
  std::vector<cv::Mat> grays;
  for (size_t i = 0; i < 10; ++i) grays.push_back(frames[i].gray);
  const auto vocab = std::make_shared<sp::Vocabulary>(
      sp::TrainFromImages(grays, sp::OrbExtractor(o.orb), sp::VocabularyOptions{}));
  for (auto _ : state) {
    sp::SparseSlam slam(seq->Camera(), seq->Baseline(), vocab, o);
    for (const auto& f : frames) slam.ProcessFrame(f.gray, f.depth, f.index, f.timestamp);
    slam.Finish();
  }
  state.SetItemsProcessed(static_cast<int64_t>(state.iterations() * frames.size()));
}
BENCHMARK(BM_TrackTum)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->UseRealTime();

}  // namespace

BENCHMARK_MAIN();
