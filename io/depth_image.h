// Depth maps on disk: 16-bit PNG holding metres x scale (KITTI depth benchmark: scale 256,
// TUM: 5000, 7-Scenes: 1000), 0 = no data. In memory: CV_32FC1 metres, 0 = invalid.
#pragma once

#include <filesystem>
#include <optional>
#include <string>

#include <opencv2/core.hpp>

namespace hsdslam::io {

// `invalid_raw` marks another raw value as "no data" (7-Scenes uses 65535).
// Throws IoError when the file is missing, does not decode, or is not 16-bit single channel.
cv::Mat ReadDepthPng(const std::filesystem::path& file, double scale,
                     std::optional<uint16_t> invalid_raw = std::nullopt);

// Writes metres x scale, rounded, clamped to 65535; non-finite and non-positive values become 0.
void WriteDepthPng(const std::filesystem::path& file, const cv::Mat& depth_m, double scale = 256.0);

// Reads a grey or colour image; throws IoError naming the file when it is missing or undecodable.
cv::Mat ReadImage(const std::filesystem::path& file, bool color);

// Throws IoError naming `file` when `img` (described as `what`, e.g. "depth map") is not
// width x height.
void CheckImageSize(const cv::Mat& img, int width, int height, const std::filesystem::path& file,
                    const std::string& what);

}  // namespace hsdslam::io
