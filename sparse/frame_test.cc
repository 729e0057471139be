#include "sparse/frame.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <opencv2/imgproc.hpp>
#include <random>
#include <set>

#include "sparse/test_scene.h"

namespace hsdslam::sparse {
namespace {

cv::Mat TexturedImage(int w, int h, uint32_t seed) {
  cv::Mat img(h, w, CV_8UC1);
  cv::RNG rng(seed);
  rng.fill(img, cv::RNG::UNIFORM, 0, 255);
  cv::GaussianBlur(img, img, cv::Size(5, 5), 1.5);
  return img;
}

TEST(Calibration, DerivedQuantities) {
  const auto c = testing::TestCalibration();
  EXPECT_DOUBLE_EQ(c->bf, 0.08 * 500.0);
  EXPECT_DOUBLE_EQ(c->th_depth, 40.0 * 0.08);
  EXPECT_EQ(c->num_levels, 8);
  EXPECT_NEAR(c->scale_factor, 1.2, 1e-12);
  EXPECT_DOUBLE_EQ(c->max_x, 640.0);
  EXPECT_DOUBLE_EQ(c->max_y, 480.0);
}

TEST(Calibration, RejectsBadInput) {
  const OrbExtractor extractor{OrbExtractorOptions{}};
  EXPECT_THROW(Calibration::Create(testing::TestCamera(), 0.0, 40, extractor),
               std::invalid_argument);
  EXPECT_THROW(Calibration::Create(testing::TestCamera(), 0.08, -1, extractor),
               std::invalid_argument);
  EXPECT_THROW(Calibration::Create(geometry::PinholeCamera(), 0.08, 40, extractor),
               std::invalid_argument);
}

TEST(Frame, DepthAndVirtualRightCoordinate) {
  const OrbExtractor extractor{OrbExtractorOptions{}};
  const auto calib = testing::TestCalibration();
  const cv::Mat gray = TexturedImage(640, 480, 3);
  // Depth varies over the image so that a wrong pixel would give a wrong value.
  cv::Mat depth(480, 640, CV_32FC1);
  for (int v = 0; v < 480; ++v) {
    for (int u = 0; u < 640; ++u) depth.at<float>(v, u) = 1.0f + 0.01f * u + 0.001f * v;
  }
  depth(cv::Rect(0, 0, 320, 480)).setTo(0.0f);  // left half invalid
  depth.at<float>(300, 400) = std::numeric_limits<float>::quiet_NaN();
  std::string warning;
  const auto f = ExtractFeatures(gray, depth, extractor, calib, &warning);
  EXPECT_TRUE(warning.empty());
  ASSERT_GT(f->N(), 200u);
  int with_depth = 0;
  for (size_t i = 0; i < f->N(); ++i) {
    const int u = static_cast<int>(std::lround(f->keys[i].pt.x));
    const int v = static_cast<int>(std::lround(f->keys[i].pt.y));
    const float d = depth.at<float>(v, u);
    if (d > 0 && std::isfinite(d)) {
      ++with_depth;
      EXPECT_FLOAT_EQ(f->depth[i], d);
      EXPECT_NEAR(f->u_right[i], f->keys_un[i].pt.x - calib->bf / d, 1e-3);
      const auto p = f->UnprojectCam(i);
      ASSERT_TRUE(p.has_value());
      EXPECT_NEAR(p->z(), d, 1e-6);
      const Eigen::Vector2d uv = calib->Project(*p);
      EXPECT_NEAR(uv.x(), f->keys_un[i].pt.x, 1e-3);
    } else {
      EXPECT_LT(f->depth[i], 0);
      EXPECT_LT(f->u_right[i], 0);
      EXPECT_FALSE(f->UnprojectCam(i).has_value());
    }
  }
  EXPECT_GT(with_depth, 50);
  EXPECT_LT(with_depth, static_cast<int>(f->N()));
}

TEST(Frame, DepthIsReadAtTheDistortedPixel) {
  const OrbExtractor extractor{OrbExtractorOptions{}};
  const geometry::PinholeCamera cam(640, 480, 517.3, 516.5, 318.6, 255.3,
                                    geometry::Distortion{0.2624, -0.9531, -0.0054, 0.0026, 1.1633});
  const auto calib = Calibration::Create(cam, 0.08, 40, extractor);
  cv::Mat depth(480, 640, CV_32FC1);
  for (int v = 0; v < 480; ++v) {
    for (int u = 0; u < 640; ++u) depth.at<float>(v, u) = 1.0f + 0.01f * u + 0.001f * v;
  }
  const auto f = ExtractFeatures(TexturedImage(640, 480, 5), depth, extractor, calib, nullptr);
  ASSERT_GT(f->N(), 100u);
  int moved = 0;
  for (size_t i = 0; i < f->N(); ++i) {
    const int u = static_cast<int>(std::lround(f->keys[i].pt.x));
    const int v = static_cast<int>(std::lround(f->keys[i].pt.y));
    EXPECT_FLOAT_EQ(f->depth[i], depth.at<float>(v, u));
    // Undistortion moves keypoints away from the centre for this lens.
    if (std::abs(f->keys_un[i].pt.x - f->keys[i].pt.x) > 1.0) ++moved;
    // uR uses the undistorted u.
    EXPECT_NEAR(f->u_right[i], f->keys_un[i].pt.x - calib->bf / f->depth[i], 1e-3);
  }
  EXPECT_GT(moved, 10);
}

// A plane (inverse depth affine in the pixel) keeps its depth everywhere; next to a jump or a
// hole a keypoint's depth is dropped when depth_edge_threshold is set, and kept when it is 0.
TEST(Frame, DepthEdgesAndHolesDropTheKeypointDepth) {
  const OrbExtractor extractor{OrbExtractorOptions{}};
  const geometry::PinholeCamera cam(640, 480, 500, 500, 320, 240);
  cv::Mat depth(480, 640, CV_32FC1);
  for (int v = 0; v < 480; ++v) {
    for (int u = 0; u < 640; ++u) {
      const float d = 1.0f / (0.2f + 0.0005f * u + 0.0003f * v);  // a slanted plane
      depth.at<float>(v, u) = u >= 320 ? 2.0f * d : d;            // behind it from u = 320
    }
  }
  for (int v = 0; v < 480; ++v) depth.at<float>(v, 100) = 0.0f;  // a column of holes
  const cv::Mat image = TexturedImage(640, 480, 9);
  for (const double threshold : {0.0, 0.03}) {
    const auto calib = Calibration::Create(cam, 0.08, 40, extractor, threshold);
    const auto f = ExtractFeatures(image, depth, extractor, calib, nullptr);
    ASSERT_GT(f->N(), 300u);
    int dropped = 0;
    for (size_t i = 0; i < f->N(); ++i) {
      const int u = static_cast<int>(std::lround(f->keys[i].pt.x));
      const int v = static_cast<int>(std::lround(f->keys[i].pt.y));
      const float d = depth.at<float>(v, u);
      const bool touches = u == 319 || u == 320 || std::abs(u - 100) <= 1;
      const int dist = std::min(std::abs(u - 320), std::abs(u - 100));
      if (touches) {
        if (threshold > 0 || d == 0.0f) {
          EXPECT_LT(f->depth[i], 0) << u << "," << v;
        } else {
          EXPECT_FLOAT_EQ(f->depth[i], d);
        }
      } else if (dist > 5) {  // farther than the step of the coarsest level
        EXPECT_FLOAT_EQ(f->depth[i], d) << u << "," << v;
      }
      if (f->depth[i] < 0) ++dropped;
    }
    if (threshold > 0) {
      EXPECT_GT(dropped, 0);
    }
  }
  EXPECT_THROW(Calibration::Create(cam, 0.08, 40, extractor, -1.0), std::invalid_argument);
}

TEST(Frame, WrongSizeDepthIsIgnoredWithAWarning) {
  const OrbExtractor extractor{OrbExtractorOptions{}};
  const auto calib = testing::TestCalibration();
  std::string warning;
  const auto f = ExtractFeatures(TexturedImage(640, 480, 7), cv::Mat(240, 320, CV_32FC1, 2.0f),
                                 extractor, calib, &warning);
  EXPECT_NE(warning.find("320x240"), std::string::npos) << warning;
  for (float d : f->depth) EXPECT_LT(d, 0);
  EXPECT_THROW(ExtractFeatures(cv::Mat(), cv::Mat(), extractor, calib, nullptr),
               std::invalid_argument);
}

TEST(Frame, BlackImageGivesNoFeaturesAndNoCrash) {
  const OrbExtractor extractor{OrbExtractorOptions{}};
  const auto f = ExtractFeatures(cv::Mat::zeros(480, 640, CV_8UC1), cv::Mat(), extractor,
                                 testing::TestCalibration(), nullptr);
  EXPECT_EQ(f->N(), 0u);
  EXPECT_TRUE(f->FeaturesInArea(320, 240, 50).empty());
}

TEST(Frame, FeaturesInAreaMatchesBruteForce) {
  const auto calib = testing::TestCalibration();
  const auto scene = testing::RandomScene(2000, 11);
  std::vector<int> point_of;
  auto f = testing::ObserveScene(scene, geometry::SE3(), calib, 0.0, true, 1, &point_of);
  ASSERT_GT(f->N(), 500u);
  // Spread the octaves to exercise the level filter.
  for (size_t i = 0; i < f->N(); ++i) f->keys_un[i].octave = static_cast<int>(i % 8);
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> ux(0, 640), uy(0, 480), ur(1, 60);
  for (int q = 0; q < 50; ++q) {
    const double x = ux(rng), y = uy(rng), r = ur(rng);
    const int lo = q % 3, hi = lo + 2;
    auto got = f->FeaturesInArea(x, y, r, lo, hi);
    std::set<int> got_set(got.begin(), got.end());
    EXPECT_EQ(got_set.size(), got.size());
    std::set<int> want;
    for (size_t i = 0; i < f->N(); ++i) {
      const auto& kp = f->keys_un[i];
      if (kp.octave < lo || kp.octave > hi) continue;
      if (std::abs(kp.pt.x - x) < r && std::abs(kp.pt.y - y) < r) want.insert(static_cast<int>(i));
    }
    EXPECT_EQ(got_set, want) << "query " << q;
  }
}

}  // namespace
}  // namespace hsdslam::sparse
