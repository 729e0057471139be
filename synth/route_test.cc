#include "synth/route.h"

#include <cmath>
#include <stdexcept>

#include <gtest/gtest.h>

namespace hsdslam::synth {
namespace {

Eigen::Vector3d Position(const Route& r, size_t i) { return r.T_map_cam(r.FrameTime(i)).Translation(); }

TEST(RouteTest, LoopSecondLapRevisitsTheFirstFromTheSameDirection) {
  RouteOptions o;
  o.preset = Preset::kLoop;
  const Route route(o);
  ASSERT_GE(route.NumFrames(), 600u);
  const size_t n = route.NumFrames();
  int revisits = 0;
  for (size_t i = n / 2; i < n; ++i) {
    double best = 1e9;
    size_t best_j = 0;
    for (size_t j = 0; j + 150 < i; ++j) {
      const double d = (Position(route, i) - Position(route, j)).norm();
      if (d < best) best = d, best_j = j;
    }
    if (best >= 2.0) continue;
    // Same direction: the optical axes agree.
    const Eigen::Vector3d zi = route.T_map_cam(route.FrameTime(i)).RotationMatrix().col(2);
    const Eigen::Vector3d zj = route.T_map_cam(route.FrameTime(best_j)).RotationMatrix().col(2);
    if (zi.dot(zj) > 0.95) ++revisits;
  }
  RecordProperty("frames", std::to_string(n));
  RecordProperty("revisits_within_2m", std::to_string(revisits));
  EXPECT_GE(revisits, 100);
}

TEST(RouteTest, SpeedsAndAccelerationsAreCarLike) {
  for (Preset p : {Preset::kLoop, Preset::kFigure8, Preset::kStreet, Preset::kShort}) {
    RouteOptions o;
    o.preset = p;
    const Route route(o);
    double prev_v = -1;
    for (size_t i = 1; i < route.NumFrames(); ++i) {
      const double v = (Position(route, i) - Position(route, i - 1)).norm() * o.rate_hz;
      EXPECT_GE(v, 4.9) << PresetName(p) << " frame " << i;
      EXPECT_LE(v, 15.01) << PresetName(p) << " frame " << i;
      if (prev_v > 0) {
        EXPECT_LT(std::abs(v - prev_v) * o.rate_hz, 2.5) << PresetName(p) << " frame " << i;
      }
      prev_v = v;
      // Height stays near the rig height; rotation per frame stays small.
      EXPECT_NEAR(Position(route, i).z(), 1.65, 0.02);
      const auto dR = route.T_map_cam(route.FrameTime(i - 1)).Inverse() * route.T_map_cam(route.FrameTime(i));
      EXPECT_LT(dR.Rotation().AngleRad(), 0.12);
    }
  }
}

TEST(RouteTest, PresetLengths) {
  RouteOptions o;
  o.preset = Preset::kShort;
  EXPECT_EQ(Route(o).NumFrames(), 100u);
  o.preset = Preset::kStreet;
  EXPECT_GE(Route(o).NumFrames(), 600u);
  o.frames = 1500;
  EXPECT_EQ(Route(o).NumFrames(), 1500u);
  o.preset = Preset::kLoop;
  EXPECT_EQ(Route(o).NumFrames(), 1500u);  // more laps
}

TEST(RouteTest, StreetNeverRevisits) {
  RouteOptions o;
  o.preset = Preset::kStreet;
  const Route route(o);
  for (size_t i = 0; i < route.NumFrames(); i += 3) {
    for (size_t j = i + 60; j < route.NumFrames(); j += 3) {
      ASSERT_GT((Position(route, i) - Position(route, j)).norm(), 10.0) << i << " " << j;
    }
  }
}

TEST(RouteTest, Figure8CrossesItself) {
  RouteOptions o;
  o.preset = Preset::kFigure8;
  const Route route(o);
  double best = 1e9;
  for (size_t i = 0; i < route.NumFrames(); ++i) {
    for (size_t j = i + 100; j < route.NumFrames(); ++j) {
      const double d = (Position(route, i) - Position(route, j)).norm();
      const double cos_axes = route.T_map_cam(route.FrameTime(i)).RotationMatrix().col(2).dot(
          route.T_map_cam(route.FrameTime(j)).RotationMatrix().col(2));
      if (std::abs(cos_axes) < 0.3) best = std::min(best, d);  // crossing at right angles
    }
  }
  RecordProperty("closest_crossing_m", std::to_string(best));
  RecordProperty("frames", std::to_string(route.NumFrames()));
  EXPECT_LT(best, 2.0);
}

TEST(RouteTest, DeterministicFromTheSeedAndOptionsAreChecked) {
  RouteOptions o;
  o.seed = 5;
  const Route a(o), b(o);
  ASSERT_EQ(a.NumFrames(), b.NumFrames());
  EXPECT_EQ(a.T_map_cam(12.3).Matrix(), b.T_map_cam(12.3).Matrix());
  o.seed = 6;
  EXPECT_NE(Route(o).T_map_cam(12.3).Matrix(), a.T_map_cam(12.3).Matrix());
  RouteOptions bad;
  bad.min_speed_mps = 20;
  EXPECT_THROW(bad.Check(), std::invalid_argument);
  EXPECT_THROW(ParsePreset("spiral"), std::invalid_argument);
  EXPECT_EQ(ParsePreset("figure8"), Preset::kFigure8);
}

TEST(RouteTest, PanStandsStillWhileTheCameraTurns) {
  RouteOptions o;
  o.preset = Preset::kPan;
  const Route route(o);
  ASSERT_EQ(route.NumFrames(), 2000u);
  EXPECT_EQ(PresetName(ParsePreset("pan")), "pan");
  const geometry::SE3 T0 = route.T_map_cam(0.0);
  double max_move = 0, min_cos = 1, max_step_deg = 0;
  for (size_t i = 1; i < route.NumFrames(); ++i) {
    const geometry::SE3 T = route.T_map_cam(route.FrameTime(i));
    const geometry::SE3 prev = route.T_map_cam(route.FrameTime(i - 1));
    max_move = std::max(max_move, (T.Translation() - T0.Translation()).norm());
    min_cos = std::min(min_cos, T.RotationMatrix().col(2).dot(T0.RotationMatrix().col(2)));
    const double step = (prev.Inverse() * T).Rotation().Log().norm() * 180.0 / M_PI;
    max_step_deg = std::max(max_step_deg, step);
  }
  EXPECT_LT(max_move, 1e-9);              // rotation in place
  EXPECT_LT(min_cos, std::cos(1.1));      // the view swings by more than 60 deg
  EXPECT_LT(max_step_deg, 2.5);           // but smoothly: at most ~2 deg per frame at 10 Hz
  EXPECT_NEAR(T0.Translation().z(), o.camera_height_m, 1e-12);
}

}  // namespace
}  // namespace hsdslam::synth
