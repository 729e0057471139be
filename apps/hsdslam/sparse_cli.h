// Pieces shared by the commands that run the sparse tracker (`sparse`, `run`).
#pragma once

#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "eval/trajectory_metrics.h"
#include "geometry/se3.h"
#include "io/sequence.h"
#include "sparse/orb_extractor.h"
#include "sparse/vocabulary.h"

namespace hsdslam::app {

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
