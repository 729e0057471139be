#include "dense/prediction.h"

#include <cmath>

#include <gtest/gtest.h>

namespace hsdslam::dense {
namespace {

const geometry::PinholeCamera kCam(80, 60, 100, 100, 40, 30);

Surfel Disc(float x, float y, float z, float r, float c = 1.0f) {
  Surfel s;
  s.position = {x, y, z};
  s.normal = {0, 0, -1};
  s.radius = r;
  s.confidence = c;
  s.color = {200, 100, 50};
  return s;
}

TEST(Prediction, FrontoParallelDiscCoversItsFootprint) {
  SurfelMap map;
  const SurfelHandle h = map.Add(Disc(0, 0, 2, 0.1f));
  const ModelPrediction p = Predict(map, kCam, {}, 0, {});
  // Projected radius 100 * 0.1 / 2 = 5 px: about pi * 25 pixels.
  EXPECT_NEAR(static_cast<double>(p.ValidPixels()), M_PI * 25.0, 10.0);
  EXPECT_EQ(p.IndexAt(40, 30), h);
  EXPECT_EQ(p.IndexAt(40, 37), kNoSurfel);
  EXPECT_FLOAT_EQ(p.vertex.at<cv::Vec3f>(32, 42)[2], 2.0f);  // ray-plane intersection
  EXPECT_NEAR(p.vertex.at<cv::Vec3f>(32, 42)[0], 2.0f * 2 / 100, 1e-6);
  EXPECT_NEAR(p.intensity.at<float>(30, 40), (0.299f * 200 + 0.587f * 100 + 0.114f * 50) / 255,
              1e-6);
  EXPECT_EQ(p.color.at<cv::Vec3b>(30, 40), cv::Vec3b(50, 100, 200));
}

TEST(Prediction, DepthTestKeepsTheNearest) {
  SurfelMap map;
  map.Add(Disc(0, 0, 3, 0.2f));
  const SurfelHandle near = map.Add(Disc(0, 0, 2, 0.05f));
  const ModelPrediction p = Predict(map, kCam, {}, 0, {});
  EXPECT_EQ(p.IndexAt(40, 30), near);
  EXPECT_FLOAT_EQ(p.vertex.at<cv::Vec3f>(30, 40)[2], 2.0f);
  EXPECT_FLOAT_EQ(p.vertex.at<cv::Vec3f>(30, 46)[2], 3.0f);  // outside the near disc
}

TEST(Prediction, ModesAndConfidenceFilter) {
  SurfelMapOptions mo;
  mo.time_window = 5;
  SurfelMap map(mo);
  Surfel old = Disc(-0.3f, 0, 2, 0.05f, 20.0f);
  old.t = 0;
  Surfel recent = Disc(0.3f, 0, 2, 0.05f, 1.0f);
  recent.t = 10;
  map.Add(old);
  map.Add(recent);
  PredictionOptions po;
  po.mode = TimeFilter::kActive;
  EXPECT_TRUE(Predict(map, kCam, {}, 10, po).IndexAt(55, 30) != kNoSurfel);
  EXPECT_TRUE(Predict(map, kCam, {}, 10, po).IndexAt(25, 30) == kNoSurfel);
  po.mode = TimeFilter::kInactive;
  EXPECT_TRUE(Predict(map, kCam, {}, 10, po).IndexAt(25, 30) != kNoSurfel);
  po.mode = TimeFilter::kAll;
  po.min_confidence = 10.0f;
  const ModelPrediction p = Predict(map, kCam, {}, 10, po);
  EXPECT_TRUE(p.IndexAt(25, 30) != kNoSurfel);
  EXPECT_TRUE(p.IndexAt(55, 30) == kNoSurfel);
}

TEST(Prediction, PoseMovesTheView) {
  SurfelMap map;
  map.Add(Disc(0, 0, 2, 0.05f));
  // Camera shifted 0.2 m right: the surfel appears 10 px left of centre.
  const geometry::SE3 T_world_cam(geometry::SO3(), geometry::Vec3(0.2, 0, 0));
  const ModelPrediction p = Predict(map, kCam, T_world_cam, 0, {});
  EXPECT_NE(p.IndexAt(30, 30), kNoSurfel);
  EXPECT_EQ(p.IndexAt(40, 30), kNoSurfel);
}

TEST(Prediction, DeterministicAcrossRuns) {
  SurfelMap map;
  for (int i = 0; i < 2000; ++i) {
    // Many overlapping coplanar discs: ties must resolve the same way every time.
    map.Add(Disc(0.001f * (i % 50) - 0.025f, 0.001f * (i / 50) - 0.02f, 1.0f, 0.01f));
  }
  const ModelPrediction a = Predict(map, kCam, {}, 0, {});
  const ModelPrediction b = Predict(map, kCam, {}, 0, {});
  EXPECT_EQ(a.index, b.index);
  EXPECT_GT(a.ValidPixels(), 0u);
}

TEST(Prediction, OcclusionCullingSkipsHiddenBlocksWithTheSameResult) {
  SurfelMap map;
  // A hole-free near wall over the left half of the image (x < 0 at 2 m)...
  for (int iy = -90; iy <= 90; ++iy) {
    for (int ix = -110; ix < 0; ++ix) map.Add(Disc(0.01f * ix, 0.01f * iy, 2.0f, 0.01f));
  }
  // ...and sparse far surfels in many blocks behind it and beside it (right half: visible).
  for (float z : {5.5f, 6.5f, 7.5f}) {
    for (float y = -1.9f; y < 2.0f; y += 0.25f) {
      for (float x = -3.9f; x < 4.0f; x += 0.25f) map.Add(Disc(x, y, z, 0.05f));
    }
  }
  PredictionOptions all;
  all.occlusion_culling = false;
  const geometry::SE3 T(geometry::SO3::Exp(geometry::Vec3(0.01, -0.02, 0.0)),
                        geometry::Vec3(0.02, 0.01, 0.0));
  const ModelPrediction culled = Predict(map, kCam, T, 0, {});
  const ModelPrediction full = Predict(map, kCam, T, 0, all);
  EXPECT_GT(culled.blocks_occluded, 10u);
  EXPECT_EQ(full.blocks_occluded, 0u);
  EXPECT_LT(culled.surfels_visited, full.surfels_visited);
  EXPECT_EQ(culled.index, full.index);
  EXPECT_EQ(cv::norm(culled.vertex, full.vertex, cv::NORM_INF), 0.0);
  size_t far_pixels = 0;  // the far surfels beside the wall are drawn
  for (int v = 0; v < kCam.height(); ++v) {
    for (int u = 0; u < kCam.width(); ++u) {
      far_pixels += culled.IndexAt(u, v) != kNoSurfel && culled.vertex.at<cv::Vec3f>(v, u)[2] > 5;
    }
  }
  EXPECT_GT(far_pixels, 50u);
  // Reusing a Predictor and its output gives the same result again.
  Predictor predictor;
  ModelPrediction reused = full;
  predictor.Predict(map, kCam, T, 0, {}, &reused);
  predictor.Predict(map, kCam, T, 0, {}, &reused);
  EXPECT_EQ(reused.index, culled.index);
  EXPECT_EQ(cv::norm(reused.vertex, culled.vertex, cv::NORM_INF), 0.0);
  EXPECT_EQ(cv::norm(reused.confidence, culled.confidence, cv::NORM_INF), 0.0);
  // `reused` started as a copy of `full` (shared cv::Mat buffers): `full` is left untouched.
  PredictionOptions nothing;
  nothing.min_confidence = 1e9f;
  const ModelPrediction before = Predict(map, kCam, T, 0, all);
  ModelPrediction copy = before;
  predictor.Predict(map, kCam, T, 0, nothing, &copy);
  EXPECT_EQ(copy.ValidPixels(), 0u);
  EXPECT_EQ(cv::norm(before.vertex, full.vertex, cv::NORM_INF), 0.0);
  EXPECT_GT(cv::countNonZero(before.confidence), 0);
}

TEST(Prediction, RejectsBadOptionsAndDistortion) {
  SurfelMap map;
  PredictionOptions po;
  po.max_depth = 0.01f;
  EXPECT_THROW(Predict(map, kCam, {}, 0, po), std::invalid_argument);
  geometry::Distortion dist;
  dist.k1 = 0.1;
  const geometry::PinholeCamera distorted(80, 60, 100, 100, 40, 30, dist);
  EXPECT_THROW(Predict(map, distorted, {}, 0, {}), std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::dense
