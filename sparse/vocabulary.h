// Our own bag-of-words vocabulary for 256-bit ORB descriptors: a tree built by hierarchical
// k-majority clustering (k-medians on bits), tf-idf word weights learned from the training images,
// the L1 similarity score and the direct index (FeatureVector) that SearchByBoW needs.
#pragma once

#include <cstdint>
#include <filesystem>
#include <map>
#include <vector>

#include <opencv2/core.hpp>

namespace hsdslam::sparse {

class OrbExtractor;

// word id -> tf-idf weight, L1-normalised
using BowVector = std::map<uint32_t, double>;
// node id -> feature indices
using FeatureVector = std::map<uint32_t, std::vector<int>>;

struct VocabularyOptions {
  int branching = 10;  // k: children per node
  int depth = 5;       // L: levels below the root (up to k^L words)
  uint64_t seed = 1;   // seeds the k-means++ style initial centres
  int kmeans_iterations = 10;  // at most, per node; stops early once assignments settle
  // Subtrees of one level are clustered concurrently (oneTBB); the result does not change.
  bool parallel = true;

  void Check() const;  // throws std::invalid_argument
};

class Vocabulary {
 public:
  Vocabulary() = default;

  // Each matrix holds one image's descriptors (N x 32 CV_8UC1; empty matrices are allowed).
  // Throws std::invalid_argument when fewer than 2 images have descriptors (no idf can be
  // learned) or a matrix has another type.
  static Vocabulary Train(const std::vector<cv::Mat>& descriptors_per_image,
                          const VocabularyOptions& o);

  // The bag of words of one image's descriptors; `features` (may be null) groups the feature
  // indices by their ancestor node `levels_up` levels above the leaves.
  void Transform(const cv::Mat& descriptors, BowVector* bow, FeatureVector* features,
                 int levels_up = 4) const;
  // The word of one descriptor (and its weight).
  uint32_t WordOf(const uint8_t* descriptor, double* weight = nullptr) const;

  // L1 score 1 - |a - b|_1 / 2 of two L1-normalised vectors, in [0, 1].
  static double Score(const BowVector& a, const BowVector& b);

  size_t NumWords() const { return word_nodes_.size(); }
  size_t NumNodes() const { return nodes_.size(); }
  bool Empty() const { return word_nodes_.empty(); }
  int Branching() const { return branching_; }
  int Depth() const { return depth_; }
  double WordWeight(uint32_t word) const;  // idf of the word

  // Our own compact little-endian binary format with a checksum.
  void Save(const std::filesystem::path& file) const;
  // Throws io::IoError naming the file when it is missing, truncated, corrupt or not a vocabulary.
  static Vocabulary Load(const std::filesystem::path& file);

 private:
  struct Node {
    uint32_t parent = 0;  // the root is its own parent
    uint32_t word = 0;    // word id when a leaf
    int depth = 0;
    double weight = 0.0;  // idf, leaves only
    std::vector<uint32_t> children;
    uint8_t descriptor[32] = {};
  };

  // Descends to a leaf; records the node `levels_up` above it (or the root) in *ancestor.
  uint32_t Descend(const uint8_t* descriptor, int ancestor_depth, uint32_t* ancestor) const;
  void IndexWords();  // word ids = leaves in node order

  int branching_ = 0;
  int depth_ = 0;
  std::vector<Node> nodes_;
  std::vector<uint32_t> word_nodes_;  // word id -> node id
};

// A vocabulary from images at hand (e.g. the first frames of a run), so that no downloaded
// vocabulary is ever needed. Extraction runs over the images in parallel; the result is
// deterministic.
Vocabulary TrainFromImages(const std::vector<cv::Mat>& grays, const OrbExtractor& extractor,
                           const VocabularyOptions& options);

}  // namespace hsdslam::sparse
