#include "sparse/orb_extractor.h"

#include <algorithm>
#include <cmath>
#include <random>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "tests/testing.h"

namespace hsdslam::sparse {
namespace {

cv::Mat LoadKitti() {
  return cv::imread(
      testing::SharedData("kitti-odometry/sequences/00/image_0/000000.png").string(),
      cv::IMREAD_GRAYSCALE);
}

double WrapDegrees(double d) {
  while (d >= 180.0) d -= 360.0;
  while (d < -180.0) d += 360.0;
  return d;
}

struct Stability {
  double repeat_rate = 0;      // fraction of keypoints found again at the mapped position
  double angle_ok_rate = 0;    // of those, fraction whose angle moved by the known rotation
  double descriptor_ok_rate = 0;  // of those, fraction with Hamming distance <= 50 (TH_LOW)
};

// Compares extractions of an image and of a transformed copy; `map` sends a level-0 point of
// the original into the copy, `rotation_deg` is the expected change of keypoint angles.
template <typename Map>
Stability Compare(const std::vector<cv::KeyPoint>& ka, const cv::Mat& da,
                  const std::vector<cv::KeyPoint>& kb, const cv::Mat& db, Map map,
                  double rotation_deg, const std::vector<double>& scales) {
  int repeated = 0;
  int angle_ok = 0;
  int desc_ok = 0;
  for (size_t i = 0; i < ka.size(); ++i) {
    const cv::Point2f p = map(ka[i].pt);
    const double tol = 1.5 * scales[ka[i].octave];
    int best = -1;
    double best_d = tol;
    for (size_t j = 0; j < kb.size(); ++j) {
      if (kb[j].octave != ka[i].octave) continue;
      const double d = cv::norm(kb[j].pt - p);
      if (d <= best_d) {
        best_d = d;
        best = static_cast<int>(j);
      }
    }
    if (best < 0) continue;
    ++repeated;
    if (std::abs(WrapDegrees(kb[best].angle - ka[i].angle - rotation_deg)) < 10.0) ++angle_ok;
    if (HammingDistance(da.ptr<uint8_t>(static_cast<int>(i)), db.ptr<uint8_t>(best)) <= 50) {
      ++desc_ok;
    }
  }
  Stability s;
  s.repeat_rate = static_cast<double>(repeated) / std::max<size_t>(ka.size(), 1);
  s.angle_ok_rate = static_cast<double>(angle_ok) / std::max(repeated, 1);
  s.descriptor_ok_rate = static_cast<double>(desc_ok) / std::max(repeated, 1);
  return s;
}

TEST(OrbExtractorOptions, CheckRejectsBadValues) {
  OrbExtractorOptions o;
  EXPECT_NO_THROW(o.Check());
  o.num_features = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.scale_factor = 1.0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.scale_factor = std::nan("");
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.num_levels = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.min_th_fast = 30;  // above ini_th_fast
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.min_th_fast = 0;
  EXPECT_THROW(OrbExtractor{o}, std::invalid_argument);
}

TEST(OrbExtractor, LevelTablesAndFeatureSeries) {
  OrbExtractor orb(OrbExtractorOptions{});
  ASSERT_EQ(orb.NumLevels(), 8);
  const auto& n = orb.FeaturesPerLevel();
  // N = 1000, s = 1.2, L = 8: about 217, 181, 151, ...
  EXPECT_EQ(n[0], 217);
  EXPECT_EQ(n[1], 181);
  EXPECT_EQ(n[2], 151);
  int sum = 0;
  for (int v : n) sum += v;
  EXPECT_EQ(sum, 1000);
  for (int l = 0; l < 8; ++l) {
    EXPECT_NEAR(orb.ScaleFactors()[l], std::pow(1.2, l), 1e-12);
    EXPECT_NEAR(orb.LevelSigma2()[l], std::pow(1.2, 2 * l), 1e-12);
    EXPECT_NEAR(orb.InvLevelSigma2()[l] * orb.LevelSigma2()[l], 1.0, 1e-12);
  }
}

TEST(OrbExtractor, CircularPatchIsSymmetric) {
  const auto umax = CircularPatchHalfWidths(15);
  ASSERT_EQ(umax.size(), 16u);
  EXPECT_EQ(umax[0], 15);
  // u <= umax[v] <=> v <= umax[u]: the patch is invariant under 90-degree rotations.
  for (int v = 0; v <= 15; ++v) {
    for (int u = 0; u <= 15; ++u) EXPECT_EQ(u <= umax[v], v <= umax[u]) << u << "," << v;
  }
}

TEST(OrbExtractor, IntensityCentroidPointsUpTheGradient) {
  const auto umax = CircularPatchHalfWidths(15);
  for (double deg : {0.0, 30.0, 95.0, 180.0, 250.0, 315.0}) {
    const double t = deg * CV_PI / 180.0;
    cv::Mat img(64, 64, CV_8UC1);
    for (int y = 0; y < 64; ++y) {
      for (int x = 0; x < 64; ++x) {
        const double ramp = (x - 32) * std::cos(t) + (y - 32) * std::sin(t);
        img.at<uint8_t>(y, x) = cv::saturate_cast<uint8_t>(128.0 + 3.0 * ramp);
      }
    }
    const float angle = IntensityCentroidAngle(img, 32, 32, umax);
    EXPECT_NEAR(WrapDegrees(angle - deg), 0.0, 1.5) << deg;
    EXPECT_GE(angle, 0.0f);
    EXPECT_LT(angle, 360.0f);
  }
}

TEST(DistributeQuadtree, KeepsTargetAndSpreadsAndPrefersStrong) {
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> ux(0.f, 400.f);
  std::uniform_real_distribution<float> uy(0.f, 100.f);
  std::vector<cv::KeyPoint> kps;
  // A dense blob of weak corners in one corner plus sparse strong corners everywhere.
  for (int i = 0; i < 2000; ++i) {
    kps.emplace_back(cv::Point2f(ux(rng) * 0.05f, uy(rng) * 0.05f), 7.f, -1.f, 10.f);
  }
  for (int i = 0; i < 300; ++i) kps.emplace_back(cv::Point2f(ux(rng), uy(rng)), 7.f, -1.f, 50.f);
  const auto kept = DistributeQuadtree(kps, 0.f, 400.f, 0.f, 100.f, 150);
  ASSERT_EQ(kept.size(), 150u);
  int in_blob = 0;
  int cells[8][2] = {};
  for (const auto& k : kept) {
    if (k.pt.x < 20.f && k.pt.y < 5.f) ++in_blob;
    const int cx = std::min(7, static_cast<int>(k.pt.x / 50.f));
    const int cy = std::min(1, static_cast<int>(k.pt.y / 50.f));
    cells[cx][cy]++;
  }
  // Uniform spreading: the blob (0.25% of the area) must not eat the budget.
  EXPECT_LT(in_blob, 30);
  for (auto& col : cells) {
    for (int c : col) EXPECT_GT(c, 0);
  }
  // Duplicated coordinates terminate and collapse to one keypoint.
  std::vector<cv::KeyPoint> same(10, cv::KeyPoint(cv::Point2f(5.f, 5.f), 7.f, -1.f, 1.f));
  same[3].response = 9.f;
  const auto one = DistributeQuadtree(same, 0.f, 10.f, 0.f, 10.f, 5);
  ASSERT_EQ(one.size(), 1u);
  EXPECT_EQ(one[0].response, 9.f);
  EXPECT_TRUE(DistributeQuadtree({}, 0.f, 10.f, 0.f, 10.f, 5).empty());
}

TEST(OrbExtractor, HammingDistance) {
  uint8_t a[32] = {};
  uint8_t b[32] = {};
  EXPECT_EQ(HammingDistance(a, b), 0);
  b[0] = 0xFF;
  b[31] = 0x01;
  b[17] = 0x30;
  EXPECT_EQ(HammingDistance(a, b), 11);
  std::fill(b, b + 32, 0xFF);
  EXPECT_EQ(HammingDistance(a, b), 256);
  // Seeded random pairs against a bit-by-bit count.
  std::mt19937 rng(5);
  for (int trial = 0; trial < 200; ++trial) {
    int expected = 0;
    for (int i = 0; i < 32; ++i) {
      a[i] = static_cast<uint8_t>(rng());
      b[i] = static_cast<uint8_t>(rng());
      for (int bit = 0; bit < 8; ++bit) expected += ((a[i] ^ b[i]) >> bit) & 1;
    }
    ASSERT_EQ(HammingDistance(a, b), expected) << trial;
  }
}

TEST(OrbExtractor, BadAndDegenerateImages) {
  OrbExtractor orb(OrbExtractorOptions{});
  std::vector<cv::KeyPoint> kps;
  cv::Mat desc;
  EXPECT_THROW(orb.Extract(cv::Mat(), &kps, &desc), std::invalid_argument);
  EXPECT_THROW(orb.Extract(cv::Mat(100, 100, CV_32FC1, cv::Scalar(0)), &kps, &desc),
               std::invalid_argument);
  EXPECT_THROW(orb.Extract(cv::Mat(100, 100, CV_8UC1), nullptr, &desc), std::invalid_argument);
  // Uniform, tiny and saturated frames give no features rather than failing.
  orb.Extract(cv::Mat(480, 640, CV_8UC1, cv::Scalar(0)), &kps, &desc);
  EXPECT_TRUE(kps.empty());
  EXPECT_EQ(desc.rows, 0);
  orb.Extract(cv::Mat(480, 640, CV_8UC1, cv::Scalar(255)), &kps, &desc);
  EXPECT_TRUE(kps.empty());
  cv::Mat tiny(12, 9, CV_8UC1);
  cv::randu(tiny, 0, 255);
  orb.Extract(tiny, &kps, &desc);
  EXPECT_TRUE(kps.empty());
  EXPECT_EQ(desc.cols, 32);
}

TEST(OrbExtractor, KittiSpreadLevelsAndAttributes) {
  HSDSLAM_REQUIRE_DATA(testing::SharedData("kitti-odometry/sequences/00/image_0/000000.png"));
  const cv::Mat img = LoadKitti();
  ASSERT_FALSE(img.empty());
  OrbExtractorOptions o;
  o.num_features = 2000;
  OrbExtractor orb(o);
  std::vector<cv::KeyPoint> kps;
  cv::Mat desc;
  orb.Extract(img, &kps, &desc);
  ASSERT_EQ(desc.rows, static_cast<int>(kps.size()));
  ASSERT_EQ(desc.cols, 32);
  ASSERT_EQ(desc.type(), CV_8UC1);
  EXPECT_LE(kps.size(), 2000u);
  EXPECT_GE(kps.size(), 1900u);

  std::vector<int> per_level(8, 0);
  bool occupied[8][4] = {};
  int prev_level = 0;
  for (const auto& k : kps) {
    ASSERT_GE(k.octave, 0);
    ASSERT_LT(k.octave, 8);
    EXPECT_GE(k.octave, prev_level) << "keypoints must come grouped by level";
    prev_level = k.octave;
    ++per_level[k.octave];
    EXPECT_GE(k.pt.x, 0.f);
    EXPECT_GE(k.pt.y, 0.f);
    EXPECT_LT(k.pt.x, img.cols);
    EXPECT_LT(k.pt.y, img.rows);
    EXPECT_GE(k.angle, 0.f);
    EXPECT_LT(k.angle, 360.f);
    EXPECT_NEAR(k.size, 31.0 * orb.ScaleFactors()[k.octave], 1e-3);
    EXPECT_GE(k.response, 7.f);  // a FAST score at or above the minimum threshold
    occupied[std::min(7, static_cast<int>(k.pt.x * 8 / img.cols))]
            [std::min(3, static_cast<int>(k.pt.y * 4 / img.rows))] = true;
  }
  int cells = 0;
  for (auto& col : occupied) {
    for (bool b : col) cells += b ? 1 : 0;
  }
  std::printf("kitti 2000: %zu keypoints, %d of 32 grid cells, per level", kps.size(), cells);
  for (int c : per_level) std::printf(" %d", c);
  std::printf("\n");
  EXPECT_GE(cells, 20) << "features must cover at least 60% of an 8x4 grid";
  for (int l = 0; l < 8; ++l) {
    const int target = orb.FeaturesPerLevel()[l];
    EXPECT_LE(per_level[l], target) << "level " << l;
    EXPECT_GE(per_level[l], 0.9 * target) << "level " << l;
  }
}

TEST(OrbExtractor, DeterministicAndParallelEqualsSerial) {
  HSDSLAM_REQUIRE_DATA(testing::SharedData("kitti-odometry/sequences/00/image_0/000000.png"));
  const cv::Mat img = LoadKitti();
  OrbExtractorOptions o;
  o.num_features = 2000;
  OrbExtractor parallel(o);
  o.parallel_levels = false;
  OrbExtractor serial(o);
  std::vector<cv::KeyPoint> k1, k2, k3;
  cv::Mat d1, d2, d3;
  parallel.Extract(img, &k1, &d1);
  parallel.Extract(img, &k2, &d2);
  serial.Extract(img, &k3, &d3);
  ASSERT_EQ(k1.size(), k2.size());
  ASSERT_EQ(k1.size(), k3.size());
  for (size_t i = 0; i < k1.size(); ++i) {
    EXPECT_EQ(k1[i].pt, k2[i].pt);
    EXPECT_EQ(k1[i].angle, k2[i].angle);
    EXPECT_EQ(k1[i].pt, k3[i].pt);
    EXPECT_EQ(k1[i].octave, k3[i].octave);
  }
  EXPECT_EQ(cv::norm(d1, d2, cv::NORM_HAMMING), 0.0);
  EXPECT_EQ(cv::norm(d1, d3, cv::NORM_HAMMING), 0.0);
}

TEST(OrbExtractor, StableUnderKnownRotation) {
  HSDSLAM_REQUIRE_DATA(testing::SharedData("kitti-odometry/sequences/00/image_0/000000.png"));
  const cv::Mat img = LoadKitti();
  OrbExtractorOptions o;
  o.num_features = 2000;
  OrbExtractor orb(o);
  cv::Mat rotated;
  cv::rotate(img, rotated, cv::ROTATE_90_CLOCKWISE);  // (x, y) -> (H - 1 - y, x)
  std::vector<cv::KeyPoint> ka, kb;
  cv::Mat da, db;
  orb.Extract(img, &ka, &da);
  orb.Extract(rotated, &kb, &db);
  const float h = static_cast<float>(img.rows);
  const Stability s = Compare(
      ka, da, kb, db, [&](cv::Point2f p) { return cv::Point2f(h - 1.f - p.y, p.x); }, 90.0,
      orb.ScaleFactors());
  std::printf("rotation 90: repeat %.3f angle-ok %.3f descriptor-ok %.3f\n", s.repeat_rate,
              s.angle_ok_rate, s.descriptor_ok_rate);
  EXPECT_GE(s.repeat_rate, 0.5);
  EXPECT_GE(s.angle_ok_rate, 0.9);
  EXPECT_GE(s.descriptor_ok_rate, 0.8);
}

TEST(OrbExtractor, StableUnderKnownTranslation) {
  HSDSLAM_REQUIRE_DATA(testing::SharedData("kitti-odometry/sequences/00/image_0/000000.png"));
  const cv::Mat img = LoadKitti();
  OrbExtractorOptions o;
  o.num_features = 2000;
  OrbExtractor orb(o);
  const int dx = 37;
  const int dy = 11;
  const cv::Mat shifted = img(cv::Rect(dx, dy, img.cols - dx, img.rows - dy)).clone();
  std::vector<cv::KeyPoint> ka, kb;
  cv::Mat da, db;
  orb.Extract(img, &ka, &da);
  orb.Extract(shifted, &kb, &db);
  // Only the original's keypoints that stay well inside the crop can be found again.
  std::vector<cv::KeyPoint> inside;
  cv::Mat dinside;
  for (size_t i = 0; i < ka.size(); ++i) {
    const double margin = 25.0 * orb.ScaleFactors()[ka[i].octave];
    if (ka[i].pt.x >= dx + margin && ka[i].pt.y >= dy + margin) {
      inside.push_back(ka[i]);
      dinside.push_back(da.row(static_cast<int>(i)));
    }
  }
  const Stability s = Compare(
      inside, dinside, kb, db,
      [&](cv::Point2f p) { return cv::Point2f(p.x - dx, p.y - dy); }, 0.0, orb.ScaleFactors());
  std::printf("translation: repeat %.3f angle-ok %.3f descriptor-ok %.3f\n", s.repeat_rate,
              s.angle_ok_rate, s.descriptor_ok_rate);
  EXPECT_GE(s.repeat_rate, 0.5);
  EXPECT_GE(s.angle_ok_rate, 0.9);
  EXPECT_GE(s.descriptor_ok_rate, 0.8);
}

TEST(OrbExtractor, ColourInputEqualsItsGreyConversion) {
  HSDSLAM_REQUIRE_DATA(testing::SharedData("7scenes/frame-000000.color.jpg"));
  const cv::Mat color =
      cv::imread(testing::SharedData("7scenes/frame-000000.color.jpg").string(), cv::IMREAD_COLOR);
  cv::Mat gray;
  cv::cvtColor(color, gray, cv::COLOR_BGR2GRAY);
  OrbExtractor orb(OrbExtractorOptions{});
  std::vector<cv::KeyPoint> k1, k2;
  cv::Mat d1, d2;
  orb.Extract(color, &k1, &d1);
  orb.Extract(gray, &k2, &d2);
  ASSERT_EQ(k1.size(), k2.size());
  EXPECT_GE(k1.size(), 900u);
  EXPECT_EQ(cv::norm(d1, d2, cv::NORM_HAMMING), 0.0);
}

}  // namespace
}  // namespace hsdslam::sparse
