// The sparse map on disk (sparse.map): keyframes (pose, keypoints, descriptors, depths, bag of
// words, covisibility weights, spanning tree), map points (position, descriptor, observations,
// normal, distance range, tracking counts) and the map's id counters, in the versioned container
// of io/binary_archive.h (magic HSDSPRS1). The covisibility order and the recognition database are
// rebuilt on load from the saved weights and bags of words (both are functions of them). The
// calibration and the vocabulary are not stored; a fingerprint of each is, and loading with a
// different camera, ORB pyramid or vocabulary is refused.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <vector>

#include "sparse/frame.h"
#include "sparse/keyframe_database.h"
#include "sparse/map.h"
#include "sparse/vocabulary.h"

namespace hsdslam::sparse {

inline constexpr uint32_t kSparseMapVersion = 1;

// Callers hold the map mutex (or own the map alone).
std::vector<uint8_t> EncodeSparseMap(const Map& map, const Calibration& calib,
                                     const Vocabulary& vocabulary);
// Fills the empty `map` and `database`; on any error they are left empty and io::IoError names
// `file`. Loaded keyframes share `calib`.
void DecodeSparseMap(const std::vector<uint8_t>& payload, const std::filesystem::path& file,
                     std::shared_ptr<const Calibration> calib, const Vocabulary& vocabulary,
                     Map* map, KeyFrameDatabase* database);

// Atomic (FILE.tmp, fsync, rename); throws io::IoError.
void SaveSparseMap(const std::filesystem::path& file, const Map& map, const Calibration& calib,
                   const Vocabulary& vocabulary);
void LoadSparseMap(const std::filesystem::path& file, std::shared_ptr<const Calibration> calib,
                   const Vocabulary& vocabulary, Map* map, KeyFrameDatabase* database);

}  // namespace hsdslam::sparse
