#include "apps/hsdslam/sparse_cli.h"

#include <algorithm>
#include <chrono>

#include <fmt/format.h>
#include <opencv2/core.hpp>

namespace hsdslam::app {

// Ground truth is exact up to rendering, so it may pin the scale hard; measured sources
// (sensor, stereo, LiDAR, networks) keep ORB-SLAM's weight. On the rendered `loop` drive, w = 10
// takes the scale error from 1 % to 0.1 %, while w = 4 costs 7-Scenes' Kinect depth 5 mm of ATE
// and predicted depth 0.1 % of t_rel (docs/BENCHMARKS.md).
double DefaultDepthWeight(const std::string& depth_source) {
  return depth_source == "gt" ? 10.0 : 1.0;
}

VocabularyChoice LoadOrTrainVocabulary(const std::string& file, const io::Sequence& seq,
                                       size_t first, size_t end, size_t train_frames,
                                       const sparse::OrbExtractorOptions& orb) {
  const auto t0 = std::chrono::steady_clock::now();
  VocabularyChoice v;
  if (!file.empty()) {
    v.vocabulary = std::make_shared<sparse::Vocabulary>(sparse::Vocabulary::Load(file));
    v.origin = file;
  } else {
    const size_t n = std::min(train_frames, end - first);
    std::vector<cv::Mat> grays;
    for (size_t i = first; i < first + n; ++i) grays.push_back(seq.LoadFrame(i).gray);
    const sparse::OrbExtractor extractor(orb);
    v.vocabulary = std::make_shared<sparse::Vocabulary>(
        sparse::TrainFromImages(grays, extractor, sparse::VocabularyOptions{}));
    v.origin = fmt::format("trained on frames {}-{}", first, first + n - 1);
  }
  v.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return v;
}

std::optional<eval::AteResult> AteAgainstGroundTruth(const io::Sequence& seq,
                                                     const std::vector<size_t>& frames,
                                                     const std::vector<double>& stamps,
                                                     const std::vector<geometry::SE3>& poses) {
  eval::AssociatedPoses pairs;
  for (size_t k = 0; k < frames.size() && k < poses.size(); ++k) {
    if (auto gt = seq.GroundTruth(frames[k])) {
      pairs.gt.push_back(*gt);
      pairs.est.push_back(poses[k]);
      pairs.stamps.push_back(k < stamps.size() ? stamps[k] : 0.0);
      pairs.gt_index.push_back(frames[k]);
      pairs.est_index.push_back(k);
    }
  }
  if (pairs.size() < 3) return std::nullopt;
  return eval::ComputeAte(pairs, eval::Alignment::kSE3);
}

}  // namespace hsdslam::app
