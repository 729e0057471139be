// Metric depth from a rectified stereo pair: OpenCV semi-global matching with a left-right
// consistency check; depth = fx * baseline / disparity (SGBM gives 1/16-pixel sub-pixel disparity).
#pragma once

#include <opencv2/core.hpp>

namespace hsdslam::depth {

struct StereoOptions {
  int num_disparities = 128;  // multiple of 16; bounds the nearest depth (fx*b/128 ~ 3 m on KITTI)
  int block_size = 5;         // odd
  int uniqueness_ratio = 10;  // percent
  int speckle_window = 100;   // pixels; 0 disables the speckle filter
  int speckle_range = 2;      // disparity levels (x16 internally)
  int pre_filter_cap = 63;
  double lr_max_diff = 1.0;   // pixels allowed between left and right disparities
  double min_disparity_px = 1.0;  // below this the depth is too far to be trusted
  double max_depth = 0.0;     // metres, 0 = no cap
  void Check() const;
};

struct StereoResult {
  cv::Mat disparity;   // CV_32FC1 pixels, 0 = invalid
  cv::Mat depth;       // CV_32FC1 metres, 0 = invalid
  cv::Mat confidence;  // CV_32FC1 in [0, 1] from the left-right agreement, 0 = invalid
};

// `left`/`right`: rectified 8-bit grey or BGR images of the same size.
StereoResult ComputeStereoDepth(const cv::Mat& left, const cv::Mat& right, double fx,
                                double baseline, const StereoOptions& options);

}  // namespace hsdslam::depth
