#include "sparse/keyframe_database.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace hsdslam::sparse {

void KeyFrameDatabase::Add(uint64_t keyframe_id, const BowVector& bow) {
  std::lock_guard<std::mutex> lock(mutex_);
  EraseLocked(keyframe_id);
  for (const auto& [word, weight] : bow) inverted_[word].push_back(keyframe_id);
  bows_[keyframe_id] = bow;
}

void KeyFrameDatabase::EraseLocked(uint64_t keyframe_id) {
  const auto it = bows_.find(keyframe_id);
  if (it == bows_.end()) return;
  for (const auto& [word, weight] : it->second) {
    auto list = inverted_.find(word);
    if (list == inverted_.end()) continue;
    std::erase(list->second, keyframe_id);
    if (list->second.empty()) inverted_.erase(list);
  }
  bows_.erase(it);
}

void KeyFrameDatabase::Erase(uint64_t keyframe_id) {
  std::lock_guard<std::mutex> lock(mutex_);
  EraseLocked(keyframe_id);
}

void KeyFrameDatabase::Clear() {
  std::lock_guard<std::mutex> lock(mutex_);
  inverted_.clear();
  bows_.clear();
}

size_t KeyFrameDatabase::Size() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return bows_.size();
}

std::vector<KeyFrameDatabase::Candidate> KeyFrameDatabase::Query(
    const BowVector& bow, const std::set<uint64_t>& exclude, double min_common_ratio) const {
  if (!std::isfinite(min_common_ratio) || min_common_ratio < 0.0 || min_common_ratio > 1.0) {
    throw std::invalid_argument(
        "KeyFrameDatabase::Query: min_common_ratio must be in [0, 1], got " +
        std::to_string(min_common_ratio));
  }
  std::lock_guard<std::mutex> lock(mutex_);
  std::unordered_map<uint64_t, int> common;
  for (const auto& [word, weight] : bow) {
    const auto list = inverted_.find(word);
    if (list == inverted_.end()) continue;
    for (uint64_t kf : list->second) {
      if (!exclude.contains(kf)) ++common[kf];
    }
  }
  int max_common = 0;
  for (const auto& [kf, n] : common) max_common = std::max(max_common, n);
  const double min_common = min_common_ratio * max_common;

  std::vector<Candidate> result;
  for (const auto& [kf, n] : common) {
    if (n < min_common) continue;
    result.push_back({kf, n, Vocabulary::Score(bow, bows_.at(kf))});
  }
  std::sort(result.begin(), result.end(), [](const Candidate& a, const Candidate& b) {
    if (a.score != b.score) return a.score > b.score;
    if (a.common_words != b.common_words) return a.common_words > b.common_words;
    return a.keyframe_id < b.keyframe_id;
  });
  return result;
}

}  // namespace hsdslam::sparse
