// TUM RGB-D benchmark sequences (rgb.txt, depth.txt, groundtruth.txt beside rgb/ and depth/).
#pragma once

#include <filesystem>
#include <memory>

#include "io/sequence.h"

namespace hsdslam::io {

// A folder holding rgb.txt (depth.txt and groundtruth.txt are optional).
bool LooksLikeTumRgbd(const std::filesystem::path& dir);

// Opens a TUM RGB-D folder. Every colour frame is associated with the nearest depth map within
// 0.02 s (frames without one keep an empty depth) and with the ground truth at its timestamp.
// Intrinsics are chosen from "freiburg1/2/3" in the folder name. Throws IoError naming the file
// (and line) for missing or malformed lists.
std::unique_ptr<Sequence> OpenTumRgbd(const std::filesystem::path& dir);

}  // namespace hsdslam::io
