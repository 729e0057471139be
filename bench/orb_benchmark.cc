// ORB extraction on real frames: 7-Scenes 640x480 with 1000 features (the TUM / 7-Scenes setting)
// and KITTI 1241x376 with 2000 features (the KITTI setting), plus bag-of-words conversion.
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>
#include <opencv2/imgcodecs.hpp>

#include "sparse/orb_extractor.h"
#include "sparse/vocabulary.h"

namespace {

namespace fs = std::filesystem;
using hsdslam::sparse::OrbExtractor;
using hsdslam::sparse::OrbExtractorOptions;

fs::path SharedData(const std::string& relative) {
  const char* env = std::getenv("HSDSLAM_SHARED");
  const fs::path root = (env != nullptr && *env != '\0') ? fs::path(env)
                                                         : fs::path(HSDSLAM_DEFAULT_SHARED_DIR);
  return root / "data" / relative;
}

cv::Mat LoadGray(const std::string& relative) {
  return cv::imread(SharedData(relative).string(), cv::IMREAD_GRAYSCALE);
}

void RunExtraction(benchmark::State& state, const std::string& image, int features,
                   bool parallel) {
  const cv::Mat gray = LoadGray(image);
  if (gray.empty()) {
    state.SkipWithError(("missing " + SharedData(image).string()).c_str());
    return;
  }
  OrbExtractorOptions o;
  o.num_features = features;
  o.parallel_levels = parallel;
  const OrbExtractor orb(o);
  std::vector<cv::KeyPoint> kps;
  cv::Mat desc;
  for (auto _ : state) {
    orb.Extract(gray, &kps, &desc);
    benchmark::DoNotOptimize(desc.data);
  }
  state.counters["keypoints"] = static_cast<double>(kps.size());
  state.SetLabel(std::to_string(gray.cols) + "x" + std::to_string(gray.rows));
}

void BM_Orb640x480_1000(benchmark::State& state) {
  RunExtraction(state, "7scenes/frame-000000.color.jpg", 1000, state.range(0) != 0);
}
BENCHMARK(BM_Orb640x480_1000)->Arg(0)->Arg(1)->ArgName("parallel")->Unit(benchmark::kMillisecond);

void BM_Orb1241x376_2000(benchmark::State& state) {
  RunExtraction(state, "kitti-odometry/sequences/00/image_0/000000.png", 2000,
                state.range(0) != 0);
}
BENCHMARK(BM_Orb1241x376_2000)->Arg(0)->Arg(1)->ArgName("parallel")->Unit(benchmark::kMillisecond);

// Bag of words of one 2000-feature KITTI frame with a k=10, L=5 vocabulary trained on 20 frames.
void BM_BowTransformKitti2000(benchmark::State& state) {
  OrbExtractorOptions o;
  o.num_features = 2000;
  const OrbExtractor orb(o);
  std::vector<cv::Mat> grays;
  for (int i = 0; i < 160; i += 8) {
    char name[80];
    std::snprintf(name, sizeof(name), "kitti-odometry/sequences/00/image_0/%06d.png", i);
    grays.push_back(LoadGray(name));
    if (grays.back().empty()) {
      state.SkipWithError("missing KITTI frames");
      return;
    }
  }
  const auto voc = hsdslam::sparse::TrainFromImages(grays, orb, {});
  std::vector<cv::KeyPoint> kps;
  cv::Mat desc;
  orb.Extract(grays[3], &kps, &desc);
  hsdslam::sparse::BowVector bow;
  hsdslam::sparse::FeatureVector fv;
  for (auto _ : state) {
    voc.Transform(desc, &bow, &fv, 4);
    benchmark::DoNotOptimize(bow.size());
  }
  state.counters["words"] = static_cast<double>(voc.NumWords());
}
BENCHMARK(BM_BowTransformKitti2000)->Unit(benchmark::kMillisecond);

// Descriptor distances, the inner loop of every matcher: 1000 x 1000 pairs of seeded descriptors.
void BM_HammingDistance1000x1000(benchmark::State& state) {
  cv::Mat desc(1000, 32, CV_8U);  // ORB: 256 bits
  cv::RNG rng(7);
  rng.fill(desc, cv::RNG::UNIFORM, 0, 256);
  for (auto _ : state) {
    int64_t sum = 0;
    for (int i = 0; i < desc.rows; ++i) {
      for (int j = 0; j < desc.rows; ++j) {
        sum += hsdslam::sparse::HammingDistance(desc.ptr<uint8_t>(i), desc.ptr<uint8_t>(j));
      }
    }
    benchmark::DoNotOptimize(sum);
  }
}
BENCHMARK(BM_HammingDistance1000x1000)->Unit(benchmark::kMillisecond);

}  // namespace

BENCHMARK_MAIN();
