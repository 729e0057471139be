// The inverted index of place recognition: for each word, the keyframes whose bag of words holds
// it. Relocalisation and loop detection query it for keyframes that look like the current one.
// Thread-safe: tracking, local mapping and loop closing share one database.
#pragma once

#include <cstdint>
#include <mutex>
#include <set>
#include <unordered_map>
#include <vector>

#include "sparse/vocabulary.h"

namespace hsdslam::sparse {

class KeyFrameDatabase {
 public:
  // Adding a keyframe id again replaces its bag of words.
  void Add(uint64_t keyframe_id, const BowVector& bow);
  void Erase(uint64_t keyframe_id);  // unknown ids are ignored
  void Clear();
  size_t Size() const;

  struct Candidate {
    uint64_t keyframe_id;
    int common_words;
    double score;  // L1 score against the query
  };
  // Keyframes sharing words with `bow` (excluding `exclude`), with common-word counts and L1
  // scores, best score first (ties: more common words, then lower id). min_common_ratio = the
  // fraction of the best common-word count a candidate must reach.
  std::vector<Candidate> Query(const BowVector& bow, const std::set<uint64_t>& exclude,
                               double min_common_ratio = 0.8) const;

 private:
  void EraseLocked(uint64_t keyframe_id);

  mutable std::mutex mutex_;
  std::unordered_map<uint32_t, std::vector<uint64_t>> inverted_;  // word -> keyframes
  std::unordered_map<uint64_t, BowVector> bows_;                  // keyframe -> its words
};

}  // namespace hsdslam::sparse
