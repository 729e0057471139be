// The full surfel map on disk (surfels.map): every attribute of every surfel, the block index and
// the frame time the map was saved at, so a loaded map continues exactly where the saved one
// stopped. Format (io/binary_archive.h, magic HSDSURF1, version kSurfelMapVersion), little-endian:
//   options: block_size_m f32, c_stable f32, time_window i32; now i32; surfels u64; blocks u64;
//   per block: key u64, lo 3xf32, hi 3xf32, max_t i32, min_t i32, count u64, then per surfel
//   (48 bytes): position 3xf32, normal 3xf32, radius, confidence, info f32, colour 3xu8,
//   state u8 (bit 0 active at `now`, bit 1 stable; checked against t and c_stable), t i32, t0 i32.
#pragma once

#include <cstdint>
#include <filesystem>
#include <vector>

#include "dense/surfel_map.h"

namespace hsdslam::dense {

inline constexpr uint32_t kSurfelMapVersion = 1;

struct LoadedSurfelMap {
  SurfelMap map;
  int32_t now = 0;  // frame time at saving (the surfels' clock)
};

std::vector<uint8_t> EncodeSurfelMap(const SurfelMap& map, int32_t now);
// `file` names the source in errors. Throws io::IoError on any malformed payload.
LoadedSurfelMap DecodeSurfelMap(const std::vector<uint8_t>& payload,
                                const std::filesystem::path& file);

// Atomic (FILE.tmp, fsync, rename); throws io::IoError.
void SaveSurfelMap(const std::filesystem::path& file, const SurfelMap& map, int32_t now);
// Throws io::IoError naming the file when it is missing, truncated, corrupt or of another version.
LoadedSurfelMap LoadSurfelMap(const std::filesystem::path& file);

}  // namespace hsdslam::dense
