#include "apps/hsdslam/sparse_cli.h"

#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <opencv2/core.hpp>
#include <stdexcept>

#include "io/error.h"

namespace hsdslam::app {

// Ground truth is exact up to rendering, so it may pin the scale hard; measured sources
// (sensor, stereo, LiDAR, networks) keep ORB-SLAM's weight. On the rendered `loop` drive, w = 10
// takes the scale error from 1 % to 0.1 %, while w = 4 costs 7-Scenes' Kinect depth 5 mm of ATE
// and predicted depth 0.1 % of t_rel (docs/BENCHMARKS.md).
double DefaultDepthWeight(const std::string& depth_source) {
  return depth_source == "gt" ? 10.0 : 1.0;
}

void AddSparseCliOptions(CLI::App& sub, SparseCliOptions& o) {
  sub.add_option("--frames", o.frames, "Number of frames to process (0 = all)")
      ->capture_default_str();
  sub.add_option("--first", o.first, "First frame to process")->capture_default_str();
  sub.add_option("--vocab", o.vocab,
                 "Vocabulary file (hsdslam vocab train); default: train on the first frames");
  sub.add_option("--vocab-frames", o.vocab_frames,
                 "Frames used to train the vocabulary when --vocab is not given")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub.add_option("--features", o.features,
                 "ORB features per frame (0: 1000, or 2000 for images wider than 1000 px)")
      ->capture_default_str();
  sub.add_option("--depth-weight", o.depth_weight,
                 "Trust in depth relative to ORB-SLAM's virtual stereo (its residual's sigma "
                 "shrinks by this factor; 0: 10 for --depth gt, else 1)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  sub.add_option("--ba-lag", o.ba_lag,
                 "Deterministic mode: frames tracked while a keyframe's local BA solves before it "
                 "is written back (1: wait for local mapping at the next frame)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub.add_option("--ba-window", o.ba_window,
                 "Keyframes optimised by one local BA (the new one and its best covisibles)")
      ->check(CLI::Range(2, 1000))
      ->capture_default_str();
  sub.add_option("--ba-fixed", o.ba_fixed,
                 "Fixed keyframes of one local BA (observers of its points outside the window)")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
}

size_t CheckedEndFrame(const io::Sequence& seq, const SparseCliOptions& o) {
  if (seq.NumFrames() == 0) throw io::IoError(seq.Root(), "the sequence has no frames");
  if (o.first >= seq.NumFrames()) {
    throw std::invalid_argument(
        fmt::format("--first {} is past the last frame ({})", o.first, seq.NumFrames() - 1));
  }
  return o.frames == 0 ? seq.NumFrames() : std::min(seq.NumFrames(), o.first + o.frames);
}

void ApplySparseCliOptions(const SparseCliOptions& cli, const geometry::PinholeCamera& camera,
                           const std::string& depth_source, sparse::SparseSlamOptions* options) {
  options->orb.num_features =
      cli.features > 0 ? cli.features : (camera.width() > 1000 ? 2000 : 1000);
  options->depth_weight =
      cli.depth_weight > 0 ? cli.depth_weight : DefaultDepthWeight(depth_source);
  options->ba_lag_frames = cli.ba_lag;
  options->mapping.ba.max_keyframes = cli.ba_window;
  options->mapping.ba.max_fixed_keyframes = cli.ba_fixed;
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
