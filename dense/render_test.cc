#include "dense/render.h"

#include <gtest/gtest.h>

#include <cmath>
#include <opencv2/imgcodecs.hpp>
#include <stdexcept>

#include "dense/dense_slam.h"
#include "dense/test_scene.h"
#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::dense {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

bool IsBackground(const cv::Vec3b& c, const cv::Vec3b& bg) { return c == bg; }

// A 20 x 10 m floor at height y = 1 (up = -y): red for x < 0, blue for x >= 0, surfels every
// 0.1 m with the given radius; a green 1 x 1 m roof 3 m above the floor around (5, 2).
SurfelMap Floor(float radius) {
  SurfelMap map;
  auto add = [&](float x, float y, float z, std::array<uint8_t, 3> rgb) {
    Surfel s;
    s.position = {x, y, z};
    s.normal = {0.0f, -1.0f, 0.0f};
    s.radius = radius;
    s.confidence = 20.0f;
    s.color = rgb;
    map.Add(s);
  };
  for (int i = 0; i < 200; ++i) {
    for (int k = 0; k < 100; ++k) {
      const float x = -10.0f + 0.1f * i + 0.05f, z = -5.0f + 0.1f * k + 0.05f;
      add(x, 1.0f, z,
          x < 0.0f ? std::array<uint8_t, 3>{255, 0, 0} : std::array<uint8_t, 3>{0, 0, 255});
    }
  }
  for (int i = 0; i < 10; ++i) {
    for (int k = 0; k < 10; ++k) add(4.55f + 0.1f * i, -2.0f, 1.55f + 0.1f * k, {0, 255, 0});
  }
  Surfel weak;  // unstable: not drawn by default
  weak.position = {-5.0f, -4.0f, 0.0f};
  weak.normal = {0.0f, -1.0f, 0.0f};
  weak.radius = 2.0f;
  weak.confidence = 1.0f;
  weak.color = {255, 255, 255};
  map.Add(weak);
  return map;
}

cv::Vec3b ColourAt(const BirdseyeView& view, const Vec3& p_world) {
  const Vec3 p = view.T_world_cam.Inverse() * p_world;
  const int u = static_cast<int>(std::lround(view.camera.fx() * p.x() / p.z() + view.camera.cx()));
  const int v = static_cast<int>(std::lround(view.camera.fy() * p.y() / p.z() + view.camera.cy()));
  EXPECT_TRUE(u >= 0 && v >= 0 && u < view.image.cols && v < view.image.rows) << u << "," << v;
  if (!(u >= 0 && v >= 0 && u < view.image.cols && v < view.image.rows)) return {};
  return view.image.at<cv::Vec3b>(v, u);
}

double Coverage(const BirdseyeView& view, const cv::Vec3b& bg) {
  // Over the floor's footprint only (the frame has a margin around it).
  int covered = 0, total = 0;
  for (double x = -9.8; x < 9.8; x += 0.13) {
    for (double z = -4.8; z < 4.8; z += 0.13) {
      ++total;
      covered += !IsBackground(ColourAt(view, Vec3(x, 1.0, z)), bg);
    }
  }
  return static_cast<double>(covered) / total;
}

TEST(Render, BirdseyeFramesTheMapFromAboveWithTheLongSideAcross) {
  const SurfelMap map = Floor(0.01f);
  BirdseyeOptions o;
  o.width_px = 100;
  o.max_height_px = 100;
  const BirdseyeView view = RenderBirdseye(map, Vec3(0, -1, 0), o);
  ASSERT_FALSE(view.image.empty());
  EXPECT_EQ(view.image.type(), CV_8UC3);
  EXPECT_EQ(view.image.cols, 100);
  // 20 x 10 m plus the margins: half as tall as wide.
  EXPECT_NEAR(view.image.rows, 50, 2);
  EXPECT_NEAR(view.metres_per_px, 20.0 * 1.1 / 100, 0.01);
  // The camera looks straight down and sits above everything.
  EXPECT_NEAR((view.T_world_cam.RotationMatrix() * Vec3::UnitZ()).dot(Vec3(0, 1, 0)), 1.0, 1e-9);
  EXPECT_LT(view.T_world_cam.Translation().y(), -2.0);
  const cv::Vec3b red(0, 0, 255), blue(255, 0, 0), green(0, 255, 0);
  EXPECT_EQ(ColourAt(view, Vec3(-6, 1, -2)), red);
  EXPECT_EQ(ColourAt(view, Vec3(-2, 1, 3)), red);
  EXPECT_EQ(ColourAt(view, Vec3(7, 1, -3)), blue);
  // The roof hides the floor under it (depth test) ...
  EXPECT_EQ(ColourAt(view, Vec3(5, 1, 2)), green);
  // ... and the unstable surfel is left out.
  EXPECT_EQ(ColourAt(view, Vec3(-5, 1, 0)), red);
  // Tiny discs (1 cm, 22 cm pixels) are drawn one pixel wide: no holes.
  EXPECT_GT(Coverage(view, o.render.background), 0.98);
  BirdseyeOptions thin = o;
  thin.render.min_radius_px = 0.0f;
  EXPECT_LT(Coverage(RenderBirdseye(map, Vec3(0, -1, 0), thin), o.render.background), 0.2);
  // Up along the other sign flips the view to the floor's underside: still the whole floor.
  const BirdseyeView below = RenderBirdseye(map, Vec3(0, 1, 0), o);
  EXPECT_EQ(below.image.cols, 100);
  EXPECT_EQ(ColourAt(below, Vec3(5, 1, 2)), blue);  // the roof is behind the floor now
}

TEST(Render, BirdseyeOfAnEmptyMapIsEmptyAndBadInputThrows) {
  const SurfelMap empty;
  EXPECT_TRUE(RenderBirdseye(empty, Vec3(0, -1, 0), {}).image.empty());
  EXPECT_THROW(RenderBirdseye(empty, Vec3::Zero(), {}), std::invalid_argument);
  BirdseyeOptions o;
  o.width_px = 2;
  EXPECT_THROW(RenderBirdseye(empty, Vec3(0, -1, 0), o), std::invalid_argument);
  RenderOptions r;
  r.max_depth = std::nanf("");
  EXPECT_THROW(r.Check(), std::invalid_argument);
}

// The map fused from exact depth, rendered from the last pose, looks like the true image there.
TEST(Render, ViewFromTheLastPoseReproducesTheImage) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(160, 120, 80, 80, 79.5, 59.5);
  DenseSlamOptions opts;
  opts.tracker.w_rgb = 0.1f;  // written with the photometric term (ElasticFusion's weight)
  opts.preprocess.bilateral_radius = 0;
  DenseSlam slam(cam, opts);
  SE3 T;
  cv::Mat depth, bgr;
  for (int k = 0; k < 4; ++k) {
    T = SE3(SO3::Exp(Vec3(0.0, 0.01 * k, 0.0)), Vec3(0.02 * k, 0.0, 0.01 * k));
    room.Render(cam, T, &depth, &bgr);
    ASSERT_TRUE(slam.Process(bgr, depth).tracked) << k;
  }
  RenderOptions ro;
  ro.min_confidence = 0.0f;  // four frames are not enough for stable surfels
  const cv::Mat img = RenderView(slam.map(), cam, T, ro);
  ASSERT_EQ(img.size(), bgr.size());
  int covered = 0;
  double abs_diff = 0.0;
  for (int v = 0; v < img.rows; ++v) {
    for (int u = 0; u < img.cols; ++u) {
      if (IsBackground(img.at<cv::Vec3b>(v, u), ro.background)) continue;
      ++covered;
      abs_diff += std::abs(img.at<cv::Vec3b>(v, u)[1] - bgr.at<cv::Vec3b>(v, u)[1]);
    }
  }
  EXPECT_GT(covered, 0.97 * img.total());
  EXPECT_LT(abs_diff / covered, 6.0);  // grey levels
  // Stable only (the default): nothing is stable yet.
  const cv::Mat stable = RenderView(slam.map(), cam, T, {});
  EXPECT_EQ(cv::countNonZero(stable.reshape(1) != 40), 0);

  const auto file = hsdslam::testing::TempDir("render") / "view.png";
  WritePng(file, img);
  const cv::Mat back = cv::imread(file.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(back.empty());
  EXPECT_EQ(cv::norm(back, img, cv::NORM_INF), 0.0);
  EXPECT_THROW(WritePng(file.parent_path() / "no" / "such" / "dir.png", img), io::IoError);
  EXPECT_THROW(WritePng(file, cv::Mat()), io::IoError);
}

}  // namespace
}  // namespace hsdslam::dense
