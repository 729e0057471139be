#include "depth/depth_colormap.h"

#include <gtest/gtest.h>

namespace hsdslam::depth {
namespace {

TEST(ColorizeDepth, NearIsBrighterThanFarAndInvalidIsBlack) {
  cv::Mat depth(10, 30, CV_32FC1, cv::Scalar(0));
  depth.colRange(0, 10).setTo(2.0f);
  depth.colRange(10, 20).setTo(40.0f);
  const cv::Mat img = ColorizeDepth(depth);
  ASSERT_EQ(img.type(), CV_8UC3);
  const cv::Vec3b near = img.at<cv::Vec3b>(5, 5), far = img.at<cv::Vec3b>(5, 15);
  EXPECT_GT(near[0] + near[1] + near[2], far[0] + far[1] + far[2]);
  EXPECT_EQ(img.at<cv::Vec3b>(5, 25), cv::Vec3b(0, 0, 0));
  EXPECT_EQ(cv::countNonZero(ColorizeDepth(cv::Mat::zeros(4, 4, CV_32FC1)).reshape(1)), 0);
}

}  // namespace
}  // namespace hsdslam::depth
