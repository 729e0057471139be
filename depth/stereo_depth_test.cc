#include "depth/stereo_depth.h"

#include <opencv2/imgproc.hpp>

#include <gtest/gtest.h>

namespace hsdslam::depth {
namespace {

// Random texture seen by a rectified pair: a plane at constant disparity `disp`.
TEST(Stereo, ConstantDisparityPlane) {
  cv::Mat tex(120, 400, CV_8U);
  cv::RNG rng(5);
  rng.fill(tex, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(tex, tex, cv::Size(3, 3), 0.8);
  const int disp = 20;
  // x_right = x_left - disp  =>  right(x) = left(x + disp).
  cv::Mat right = cv::Mat::zeros(tex.size(), CV_8U);
  tex(cv::Rect(disp, 0, tex.cols - disp, tex.rows)).copyTo(right(cv::Rect(0, 0, tex.cols - disp,
                                                                       tex.rows)));
  StereoOptions o;
  o.num_disparities = 48;
  const double fx = 500, b = 0.5;
  const StereoResult r = ComputeStereoDepth(tex, right, fx, b, o);
  int valid = 0, good = 0;
  for (int y = 10; y < tex.rows - 10; ++y) {
    for (int x = 60; x < tex.cols - 30; ++x) {
      const float z = r.depth.at<float>(y, x);
      if (z <= 0) continue;
      ++valid;
      if (std::abs(z - fx * b / disp) < 0.01 * fx * b / disp) ++good;
      EXPECT_GT(r.confidence.at<float>(y, x), 0.0f);
    }
  }
  const int total = (tex.rows - 20) * (tex.cols - 90);
  EXPECT_GT(valid, total * 0.9);
  EXPECT_GT(good, valid * 0.98);
}

TEST(Stereo, BadInput) {
  const cv::Mat a(50, 80, CV_8U, cv::Scalar(0)), b(40, 80, CV_8U, cv::Scalar(0));
  StereoOptions o;
  EXPECT_THROW(ComputeStereoDepth(a, b, 500, 0.5, o), std::invalid_argument);
  EXPECT_THROW(ComputeStereoDepth(a, a, 500, 0.0, o), std::invalid_argument);
  EXPECT_THROW(ComputeStereoDepth(cv::Mat(), a, 500, 0.5, o), std::invalid_argument);
  o.num_disparities = 20;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o.num_disparities = 64;
  o.block_size = 4;
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::depth
