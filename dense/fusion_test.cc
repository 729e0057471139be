#include "dense/fusion.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <vector>

#include "dense/test_scene.h"

namespace hsdslam::dense {
namespace {

TEST(Fusion, RadiusAndConfidenceFormulas) {
  EXPECT_FLOAT_EQ(SurfelRadius(2.0f, -1.0f, 500.0f), std::sqrt(2.0f) * 2.0f / 500.0f);
  EXPECT_FLOAT_EQ(SurfelRadius(2.0f, 0.8f, 500.0f), std::sqrt(2.0f) * 2.0f / 500.0f / 0.8f);
  EXPECT_FLOAT_EQ(SurfelRadius(2.0f, 0.1f, 500.0f), 2.0f * std::sqrt(2.0f) * 2.0f / 500.0f);
  const geometry::PinholeCamera cam(640, 480, 500, 500, 320, 240);
  FusionOptions o;
  EXPECT_FLOAT_EQ(MeasurementConfidence(320, 240, cam, o), 1.0f);
  // The default normaliser is the half diagonal: 400 px at 640x480.
  EXPECT_NEAR(MeasurementConfidence(0, 0, cam, o), std::exp(-1.0 / (2 * 0.36)), 1e-6);
  o.radial_normaliser_px = 200;
  EXPECT_NEAR(MeasurementConfidence(320 + 200, 240, cam, o), std::exp(-1.0 / (2 * 0.36)), 1e-6);
}

TEST(Fusion, PreprocessCutsInvalidDepthAndChecksSizes) {
  const geometry::PinholeCamera cam(8, 6, 10, 10, 4, 3);
  cv::Mat depth(6, 8, CV_32F, cv::Scalar(2.0f));
  depth.at<float>(1, 1) = std::numeric_limits<float>::quiet_NaN();
  depth.at<float>(1, 2) = std::numeric_limits<float>::infinity();
  depth.at<float>(1, 3) = 0.1f;   // below min_depth
  depth.at<float>(1, 4) = 100.f;  // beyond max_depth
  const cv::Mat gray(6, 8, CV_8U, cv::Scalar(128));
  const InputFrame f = Preprocess(gray, depth, cam, {});
  for (int u = 1; u <= 4; ++u) EXPECT_EQ(f.depth.at<float>(1, u), 0.0f) << u;
  EXPECT_TRUE(std::isnan(f.vertex.at<cv::Vec3f>(1, 1)[2]));
  EXPECT_FLOAT_EQ(f.depth.at<float>(3, 3), 2.0f);
  // The interior of a flat wall gets a normal facing the camera.
  EXPECT_NEAR(f.normal.at<cv::Vec3f>(4, 5)[2], -1.0f, 1e-5);
  EXPECT_NEAR(f.intensity.at<float>(0, 0), 128.0f / 255.0f, 1e-6);
  EXPECT_THROW(Preprocess(gray, cv::Mat(5, 8, CV_32F, cv::Scalar(1.0f)), cam, {}),
               std::invalid_argument);
  EXPECT_THROW(Preprocess(gray, cv::Mat(6, 8, CV_16U, cv::Scalar(1)), cam, {}),
               std::invalid_argument);
  PreprocessOptions bad;
  bad.max_depth = 0.1f;
  EXPECT_THROW(Preprocess(gray, depth, cam, bad), std::invalid_argument);
}

// Fusing exact depth from known poses must reproduce the walls: a large room (surfaces at about
// 10 m) seen from five poses.
TEST(Fusion, ExactDepthFromKnownPosesReproducesTheSurface) {
  testing::BoxRoom room;
  room.half = {10.0, 4.0, 12.0};
  const geometry::PinholeCamera cam(160, 120, 120, 120, 79.5, 59.5);
  SurfelMap map;
  PreprocessOptions pre;
  FusionOptions fo;
  size_t added_first = 0;
  for (int k = 0; k < 5; ++k) {
    const geometry::SE3 T_world_cam(geometry::SO3::Exp(geometry::Vec3(0.02 * k, 0.1 * k, 0)),
                                    geometry::Vec3(0.2 * k, 0.05 * k, 0.3 * k));
    cv::Mat depth, bgr;
    room.Render(cam, T_world_cam, &depth, &bgr);
    const InputFrame f = Preprocess(bgr, depth, cam, pre);
    const ModelPrediction index = Predict(map, cam, T_world_cam, k, {});
    const FusionStats st = Fuse(map, f, index, cam, T_world_cam, k, fo);
    if (k == 0) added_first = st.added;
    if (k > 0) {
      EXPECT_GT(st.merged, 0u) << k;
    }
  }
  EXPECT_GT(added_first, 160u * 120u / 5);  // every other pixel in x and y, less the borders
  double sum = 0.0;
  size_t n = 0;
  map.ForEach([&](const Surfel& s) {
    sum += room.Distance(s.position.cast<double>());
    ++n;
  });
  ASSERT_GT(n, 0u);
  EXPECT_LT(sum / n, 0.02);
  std::printf("fused %zu surfels, mean distance to the walls %.5f m\n", n, sum / n);
}

TEST(Fusion, RefusingTheSameFrameMergesInsteadOfAdding) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(80, 60, 60, 60, 39.5, 29.5);
  cv::Mat depth, bgr;
  room.Render(cam, {}, &depth, &bgr);
  FusionOptions fo;
  fo.new_surfel_stride = 1;
  SurfelMap map;
  const InputFrame f = Preprocess(bgr, depth, cam, {});
  Fuse(map, f, Predict(map, cam, {}, 0, {}), cam, {}, 0, fo);
  const size_t first = map.size();
  const FusionStats st = Fuse(map, f, Predict(map, cam, {}, 1, {}), cam, {}, 1, fo);
  EXPECT_LT(st.added, first / 20);
  EXPECT_GT(st.merged, first / 2);
}

TEST(Fusion, RedundantTwinsAreMergedOnlyWhenEnabled) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(80, 60, 60, 60, 39.5, 29.5);
  cv::Mat depth, bgr;
  room.Render(cam, {}, &depth, &bgr);
  const InputFrame f = Preprocess(bgr, depth, cam, {});
  FusionOptions fo;  // new surfels on every second pixel (EF)
  SurfelMap base;
  Fuse(base, f, Predict(base, cam, {}, 0, {}), cam, {}, 0, fo);
  // Every surfel made stable (so that this frame's averaging barely moves it) and given a twin
  // 0.45 radii along its plane (a redundant copy, e.g. from drift).
  SurfelMap doubled;
  base.ForEach([&](const Surfel& s) {
    Surfel a = s;
    a.confidence = 20.0f;
    a.info = 0.0f;  // unknown: weighs as its confidence in measurements
    doubled.Add(a);
    a.position += 0.45f * s.radius * s.normal.unitOrthogonal();
    a.confidence = 15.0f;
    doubled.Add(a);
  });
  ASSERT_EQ(doubled.size(), 2 * base.size());

  // The next frame from a slightly different pose (pixel centres no longer on the surfels').
  const geometry::SE3 T1(geometry::SO3::Exp(geometry::Vec3(0.002, -0.003, 0.001)),
                         geometry::Vec3(0.004, -0.003, 0.002));
  room.Render(cam, T1, &depth, &bgr);
  const InputFrame f1 = Preprocess(bgr, depth, cam, {});
  FusionOptions off = fo;
  off.redundant_dist_factor = 0.0f;
  SurfelMap kept = doubled;
  const FusionStats st_off = Fuse(kept, f1, Predict(kept, cam, T1, 1, {}), cam, T1, 1, off);
  EXPECT_EQ(st_off.merged_redundant, 0u);

  SurfelMap cleaned = doubled;
  const FusionStats st = Fuse(cleaned, f1, Predict(cleaned, cam, T1, 1, {}), cam, T1, 1, fo);
  // Found only where both twins win neighbouring index-map pixels (a twin hidden entirely behind
  // the other is not; if unstable it times out).
  EXPECT_GT(st.merged_redundant, base.size() * 9 / 10);
  std::printf("redundant twins merged: %zu of %zu\n", st.merged_redundant, base.size());
  EXPECT_EQ(cleaned.size() + st.merged_redundant, kept.size());
  // The merged surfels still lie on the surface: nothing moved off the walls.
  double worst = 0.0;
  cleaned.ForEach(
      [&](const Surfel& s) { worst = std::max(worst, room.Distance(s.position.cast<double>())); });
  EXPECT_LT(worst, 0.02);
  // Deterministic.
  SurfelMap again = doubled;
  const FusionStats st2 = Fuse(again, f1, Predict(again, cam, T1, 1, {}), cam, T1, 1, fo);
  EXPECT_EQ(st2.merged_redundant, st.merged_redundant);
  EXPECT_EQ(again.size(), cleaned.size());
}

// A wall at 10 m seen twice, the second time 0.4 m farther (a network-like depth error): with a
// relative noise of 5 % the two measurements are the same surface (gate 3 sigma of their
// difference, about 2 m) and merge; with 0.1 % noise (gate: the 5 cm floor) they do not.
TEST(Fusion, NoiseModelSizesTheAssociationGate) {
  const geometry::PinholeCamera cam(40, 30, 40, 40, 19.5, 14.5);
  const cv::Mat gray(30, 40, CV_8U, cv::Scalar(100));
  auto run = [&](double k) {
    SurfelMap map;
    FusionOptions fo;
    fo.noise = io::DepthNoiseModel::Relative(k);
    fo.new_surfel_stride = 1;
    fo.redundant_dist_factor = 0.0f;
    PreprocessOptions pre;
    pre.bilateral_radius = 0;
    const geometry::SE3 T;
    Fuse(map, Preprocess(gray, cv::Mat(30, 40, CV_32F, cv::Scalar(10.0f)), cam, pre),
         Predict(map, cam, T, 0, {}), cam, T, 0, fo);
    const size_t first = map.size();
    const FusionStats st =
        Fuse(map, Preprocess(gray, cv::Mat(30, 40, CV_32F, cv::Scalar(10.4f)), cam, pre),
             Predict(map, cam, T, 1, {}), cam, T, 1, fo);
    return std::pair<size_t, FusionStats>(first, st);
  };
  const auto [n_wide, wide] = run(0.05);
  EXPECT_GT(wide.merged, n_wide / 2);
  EXPECT_LT(wide.added, n_wide / 10);
  const auto [n_tight, tight] = run(0.001);
  EXPECT_EQ(tight.merged, 0u);
  EXPECT_GT(tight.added + tight.removed_free_space, n_tight / 2);
}

// Averages weight each measurement by alpha / sigma(z)^2: a wall measured at 4.0 m and then at
// 4.2 m with 5 % relative noise fuses to the inverse-variance mean, nearer 4.0 m than 4.1 m.
TEST(Fusion, AveragesWeightMeasurementsByTheirInformation) {
  const geometry::PinholeCamera cam(40, 30, 40, 40, 19.5, 14.5);
  const cv::Mat gray(30, 40, CV_8U, cv::Scalar(100));
  SurfelMap map;
  FusionOptions fo;
  fo.noise = io::DepthNoiseModel::Relative(0.05);
  fo.new_surfel_stride = 1;
  fo.redundant_dist_factor = 0.0f;
  PreprocessOptions pre;
  pre.bilateral_radius = 0;
  const geometry::SE3 T;
  Fuse(map, Preprocess(gray, cv::Mat(30, 40, CV_32F, cv::Scalar(4.0f)), cam, pre),
       Predict(map, cam, T, 0, {}), cam, T, 0, fo);
  Fuse(map, Preprocess(gray, cv::Mat(30, 40, CV_32F, cv::Scalar(4.2f)), cam, pre),
       Predict(map, cam, T, 1, {}), cam, T, 1, fo);
  const double w0 = 1.0 / (0.2 * 0.2), w1 = 1.0 / (0.21 * 0.21);
  const double expected = (w0 * 4.0 + w1 * 4.2) / (w0 + w1);
  size_t n = 0;
  map.ForEach([&](const Surfel& s) {
    if (s.confidence < 1.5f) return;  // merged ones (two measurements)
    EXPECT_NEAR(s.position.z(), expected, 2e-3);
    EXPECT_GT(s.info, 0.0f);
    ++n;
  });
  EXPECT_GT(n, 10u);
}

}  // namespace
}  // namespace hsdslam::dense
