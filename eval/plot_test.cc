#include "eval/plot.h"

#include <cmath>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::eval {
namespace {

using geometry::Vec3;

TrajectoryPlotData Loop(size_t n) {
  TrajectoryPlotData d;
  double dist = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const double a = 2.0 * M_PI * static_cast<double>(i) / static_cast<double>(n);
    // A KITTI-like drive: x right, y down (nearly flat), z forward; 200 m by 100 m.
    d.gt.emplace_back(100.0 * std::cos(a), 0.5 * std::sin(3 * a), 50.0 * std::sin(a));
    d.est_aligned.push_back(d.gt.back() + Vec3(2.0 * std::sin(a), 0.0, 1.0));
    d.errors_m.push_back((d.est_aligned.back() - d.gt.back()).norm());
    if (i > 0) dist += (d.gt[i] - d.gt[i - 1]).norm();
    d.distance_m.push_back(dist);
  }
  return d;
}

size_t CountColour(const cv::Mat& img, cv::Vec3b bgr, int tol) {
  size_t n = 0;
  for (int r = 0; r < img.rows; ++r) {
    for (int c = 0; c < img.cols; ++c) {
      const cv::Vec3b p = img.at<cv::Vec3b>(r, c);
      if (std::abs(p[0] - bgr[0]) <= tol && std::abs(p[1] - bgr[1]) <= tol &&
          std::abs(p[2] - bgr[2]) <= tol) {
        ++n;
      }
    }
  }
  return n;
}

TEST(Plot, TopViewUsesTheTwoLargestAxes) {
  const TrajectoryPlotData d = Loop(200);
  EXPECT_EQ(TopViewAxes(d.gt), std::make_pair(0, 2));
  std::vector<Vec3> xy = {{0, 0, 0}, {10, 5, 0.1}, {-3, 8, 0.0}};
  EXPECT_EQ(TopViewAxes(xy), std::make_pair(0, 1));
}

TEST(Plot, RendersBothCurvesAndWritesAPng) {
  const TrajectoryPlotData d = Loop(400);
  TrajectoryPlotOptions o;
  o.title = "unit test";
  const cv::Mat img = RenderTrajectoryPlot(d, o);
  ASSERT_EQ(img.type(), CV_8UC3);
  EXPECT_EQ(img.cols, o.width);
  EXPECT_EQ(img.rows, o.height);
  // The estimate (blue) appears in the left half, the error curve (red) in the right half.
  const cv::Mat left = img(cv::Rect(0, 0, img.cols / 2, img.rows));
  const cv::Mat right = img(cv::Rect(img.cols / 2, 0, img.cols / 2, img.rows));
  EXPECT_GT(CountColour(left, {200, 90, 0}, 30), 200u);
  EXPECT_EQ(CountColour(right, {200, 90, 0}, 20), 0u);
  EXPECT_GT(CountColour(right, {30, 30, 210}, 20), 300u);

  const auto file = testing::TempDir("plot") / "sub" / "plot.png";
  WriteTrajectoryPlot(file, d, o);
  const cv::Mat back = cv::imread(file.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(back.empty());
  EXPECT_EQ(cv::norm(back, img, cv::NORM_INF), 0.0);
}

TEST(Plot, BadInputIsRejected) {
  TrajectoryPlotData d = Loop(10);
  d.errors_m.pop_back();
  EXPECT_THROW(RenderTrajectoryPlot(d, {}), std::invalid_argument);
  EXPECT_THROW(RenderTrajectoryPlot(TrajectoryPlotData{}, {}), std::invalid_argument);
  TrajectoryPlotOptions o;
  o.width = 10;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  // A standing camera (zero extent, zero distance) still renders.
  TrajectoryPlotData still;
  for (int i = 0; i < 5; ++i) {
    still.gt.emplace_back(1, 2, 3);
    still.est_aligned.emplace_back(1, 2, 3);
    still.errors_m.push_back(0.0);
    still.distance_m.push_back(0.0);
  }
  EXPECT_NO_THROW(RenderTrajectoryPlot(still, {}));
  const auto dir = testing::TempDir("plot_bad");
  EXPECT_THROW(WriteTrajectoryPlot(dir / "x.unknownext", Loop(10), {}), io::IoError);
}

}  // namespace
}  // namespace hsdslam::eval
