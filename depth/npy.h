// Minimal NumPy .npy reader/writer for 2-D float depth maps (format versions 1-3, C or Fortran
// order, little-endian float32/float64 and 16-bit unsigned), as written by numpy.save.
#pragma once

#include <filesystem>

#include <opencv2/core.hpp>

namespace hsdslam::depth {

// Returns a CV_32FC1 matrix. A (1, H, W) or (H, W, 1) array is accepted as (H, W).
// Throws io::IoError naming the file for anything else.
cv::Mat ReadNpy(const std::filesystem::path& file);

// Writes a CV_32FC1 matrix as a version 1.0 float32 C-order array.
void WriteNpy(const std::filesystem::path& file, const cv::Mat& m);

}  // namespace hsdslam::depth
