// Microsoft 7-Scenes sequences: frame-XXXXXX.color.jpg|depth.png|pose.txt in one folder.
#pragma once

#include <filesystem>
#include <memory>

#include "io/sequence.h"

namespace hsdslam::io {

// A folder holding at least one frame-XXXXXX.color.(jpg|png).
bool LooksLikeSevenScenes(const std::filesystem::path& dir);

// Opens a 7-Scenes folder: millimetre depth (0 and 65535 invalid), 4x4 camera-to-world poses
// projected onto the nearest rotation, intrinsics from camera-intrinsics.txt when present (else
// fx = fy = 585, cx = 320, cy = 240), 30 Hz with timestamps frame number / 30.
std::unique_ptr<Sequence> OpenSevenScenes(const std::filesystem::path& dir);

}  // namespace hsdslam::io
