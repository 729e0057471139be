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
