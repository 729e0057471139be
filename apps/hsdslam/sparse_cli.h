// Pieces shared by the commands that run the sparse tracker (`sparse`, `run`).
#pragma once

#include <CLI/CLI.hpp>
#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "eval/trajectory_metrics.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "io/sequence.h"
#include "sparse/orb_extractor.h"
#include "sparse/sparse_slam.h"
#include "sparse/vocabulary.h"

namespace hsdslam::app {

// The options of every command that runs the sparse tracker.
struct SparseCliOptions {
  size_t frames = 0;  // 0 = all
  size_t first = 0;
  std::string vocab;
  size_t vocab_frames = 20;
  int features = 0;           // 0: 1000 below 1000 px width, else 2000
  double depth_weight = 0.0;  // 0: by depth source (DefaultDepthWeight)
  size_t ba_lag = sparse::SparseSlamOptions{}.ba_lag_frames;
  int ba_window = sparse::LocalBAOptions{}.max_keyframes;
  int ba_fixed = sparse::LocalBAOptions{}.max_fixed_keyframes;
};

void AddSparseCliOptions(CLI::App& sub, SparseCliOptions& options);

// One past the last frame to process. Throws for a sequence without frames or --first past its
// end.
size_t CheckedEndFrame(const io::Sequence& seq, const SparseCliOptions& options);

// Feature count and depth weight of the tracker, the options' 0s resolved for the camera and the
// depth source.
void ApplySparseCliOptions(const SparseCliOptions& cli, const geometry::PinholeCamera& camera,
                           const std::string& depth_source, sparse::SparseSlamOptions* options);

// Trust in depth for the sparse BA by depth source (SparseSlamOptions::depth_weight).
double DefaultDepthWeight(const std::string& depth_source);

struct VocabularyChoice {
  std::shared_ptr<const sparse::Vocabulary> vocabulary;
  std::string origin;  // the file, or which frames it was trained on
  double ms = 0;
};

// The user's file when given, else a vocabulary trained on the first `train_frames` frames from
// `first` (at most up to `end`).
VocabularyChoice LoadOrTrainVocabulary(const std::string& file, const io::Sequence& seq,
                                       size_t first, size_t end, size_t train_frames,
                                       const sparse::OrbExtractorOptions& orb);

// SE3 ATE of poses of the given frames against the sequence's ground truth; none with fewer than
// 3 frames that have one.
std::optional<eval::AteResult> AteAgainstGroundTruth(const io::Sequence& seq,
                                                     const std::vector<size_t>& frames,
                                                     const std::vector<double>& stamps,
                                                     const std::vector<geometry::SE3>& poses);

}  // namespace hsdslam::app
