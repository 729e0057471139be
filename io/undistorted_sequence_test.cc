#include "io/undistorted_sequence.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

#include "tests/testing.h"

namespace hsdslam::io {
namespace {

// One bright dot where a distorted camera images the normalised point (0.5, 0.35); depth 2 m.
class DotSequence : public Sequence {
 public:
  std::string Format() const override { return "dot"; }
  std::filesystem::path Root() const override { return "/dot"; }
  size_t NumFrames() const override { return 1; }
  Frame LoadFrame(size_t i) const override {
    Frame f;
    f.index = i;
    f.gray = cv::Mat::zeros(120, 160, CV_8UC1);
    const auto uv = Camera().Project(Eigen::Vector3d(0.5, 0.35, 1.0));
    cv::circle(f.gray,
               cv::Point(static_cast<int>(std::lround((*uv).x())),
                         static_cast<int>(std::lround((*uv).y()))),
               2, cv::Scalar(255), -1);
    f.depth = cv::Mat(120, 160, CV_32FC1, cv::Scalar(2.0f));
    return f;
  }
  double Timestamp(size_t) const override { return 0; }
  std::string FrameName(size_t) const override { return "0"; }
  geometry::PinholeCamera Camera() const override {
    return geometry::PinholeCamera(160, 120, 100, 100, 80, 60, {-0.3, 0.1, 0.001, -0.002, 0});
  }
  double RateHz() const override { return 30; }
  std::vector<Channel> Channels() const override { return {Channel::kDepth}; }
  std::optional<geometry::SE3> GroundTruth(size_t) const override { return std::nullopt; }
};

TEST(UndistortedSequence, MovesThePixelToItsPinholePosition) {
  const UndistortedSequence seq(std::make_unique<DotSequence>());
  EXPECT_TRUE(seq.Camera().distortion().IsZero());
  EXPECT_DOUBLE_EQ(seq.Camera().fx(), 100);
  const Frame f = seq.LoadFrame(0);
  ASSERT_EQ(f.gray.size(), cv::Size(160, 120));
  const cv::Moments m = cv::moments(f.gray);
  ASSERT_GT(m.m00, 0);
  const double x = m.m10 / m.m00, y = m.m01 / m.m00;  // the dot's centre
  // The ideal pinhole camera sees (0.5, 0.35) at (130, 95); the distorted image had it ~8 px off.
  EXPECT_NEAR(x, 130, 1.0);
  EXPECT_NEAR(y, 95, 1.0);
  const auto distorted = DotSequence().Camera().Project(Eigen::Vector3d(0.5, 0.35, 1.0));
  EXPECT_GT(std::abs((*distorted).x() - 130) + std::abs((*distorted).y() - 95), 5.0);
  // Depth by nearest neighbour: only the measured value (or 0 off the image), nothing between.
  double lo = 0, hi = 0;
  cv::minMaxLoc(f.depth, &lo, &hi);
  EXPECT_EQ(hi, 2.0);
  EXPECT_TRUE(lo == 0.0 || lo == 2.0);
}

TEST(UndistortedSequence, OnlyWrapsDistortedCameras) {
  EXPECT_NE(
      dynamic_cast<UndistortedSequence*>(UndistortIfNeeded(std::make_unique<DotSequence>()).get()),
      nullptr);
}

TEST(UndistortedSequence, TumFreiburg1IsUndistortedForTheDenseSide) {
  const auto dir = testing::SharedData("tum-rgbd/rgbd_dataset_freiburg1_xyz_first37");
  if (!std::filesystem::exists(dir)) GTEST_SKIP() << "no TUM excerpt at " << dir;
  const std::unique_ptr<Sequence> raw = OpenSequence(dir);
  ASSERT_FALSE(raw->Camera().distortion().IsZero());  // freiburg1 has lens distortion
  const std::unique_ptr<Sequence> seq = UndistortIfNeeded(OpenSequence(dir));
  EXPECT_TRUE(seq->Camera().distortion().IsZero());
  const Frame a = raw->LoadFrame(0), b = seq->LoadFrame(0);
  ASSERT_EQ(a.color.size(), b.color.size());
  ASSERT_EQ(a.depth.size(), b.depth.size());
  EXPECT_GT(cv::norm(a.gray, b.gray, cv::NORM_L1), 0.0);  // the images did change
  // Nearest-neighbour depth: every undistorted value is one the sensor measured (or 0).
  std::vector<float> measured(a.depth.begin<float>(), a.depth.end<float>());
  std::sort(measured.begin(), measured.end());
  for (int r = 0; r < b.depth.rows; r += 7) {
    for (int c = 0; c < b.depth.cols; c += 7) {
      const float d = b.depth.at<float>(r, c);
      EXPECT_TRUE(d == 0 || std::binary_search(measured.begin(), measured.end(), d));
    }
  }
}

}  // namespace
}  // namespace hsdslam::io
