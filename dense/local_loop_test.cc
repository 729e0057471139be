#include "dense/local_loop.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <optional>

#include "dense/dense_slam.h"
#include "dense/test_scene.h"

namespace hsdslam::dense {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

// A prediction of w x h pixels with no surface anywhere.
ModelPrediction EmptyPrediction(int w, int h) {
  ModelPrediction p;
  p.width = w;
  p.height = h;
  p.vertex = cv::Mat(h, w, CV_32FC3, cv::Scalar(kNaN, kNaN, kNaN));
  p.normal = cv::Mat(h, w, CV_32FC3, cv::Scalar(kNaN, kNaN, kNaN));
  p.color = cv::Mat(h, w, CV_8UC3, cv::Scalar(0, 0, 0));
  p.t0 = cv::Mat(h, w, CV_32S, cv::Scalar(-1));
  p.index.assign(static_cast<size_t>(w) * h, kNoSurfel);
  return p;
}

void SetPixel(ModelPrediction* p, int u, int v, const cv::Vec3f& x, int t0, SurfelHandle h) {
  p->vertex.at<cv::Vec3f>(v, u) = x;
  p->normal.at<cv::Vec3f>(v, u) = cv::Vec3f(0, 0, -1);
  p->t0.at<int32_t>(v, u) = t0;
  p->index[static_cast<size_t>(v) * p->width + u] = h;
}

TEST(LocalLoopOptions, CheckRejectsBadValues) {
  LocalLoopOptions o;
  EXPECT_NO_THROW(o.Check());
  o.every_n_frames = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.min_inactive_coverage = 1.5f;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.max_cov_diag = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.grid_step_px = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.min_correction_m = -1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.graph.k = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  DenseSlamOptions d;
  d.local_loop.w_rgb = -1;
  EXPECT_THROW(d.Check(), std::invalid_argument);
}

// Grid cells where both predictions have a surface give a point constraint (active point from the
// map's pose to the registered one, at time now) and a pin (the inactive point at its own time).
TEST(LocalLoopConstraints, PointsMoveByTheRegistrationAndPinsHoldTheOldSurface) {
  ModelPrediction active = EmptyPrediction(40, 20), inactive = EmptyPrediction(40, 20);
  SetPixel(&active, 5, 5, {0.1f, 0.2f, 2.0f}, 90, MakeHandle(1, 0));
  SetPixel(&inactive, 5, 5, {0.1f, 0.2f, 2.1f}, 7, MakeHandle(0, 3));
  SetPixel(&active, 25, 5, {0.3f, 0.0f, 3.0f}, 91, MakeHandle(1, 1));  // no inactive surface
  SetPixel(&inactive, 15, 15, {0.0f, 0.0f, 4.0f}, 8, MakeHandle(0, 4));  // no active surface
  SetPixel(&active, 6, 5, {0.0f, 0.0f, 1.0f}, 90, MakeHandle(1, 2));  // off the grid
  SetPixel(&inactive, 6, 5, {0.0f, 0.0f, 1.0f}, 7, MakeHandle(0, 5));
  const SE3 T(SO3::Exp(Vec3(0, 0.1, 0)), Vec3(1, 2, 3));
  const SE3 T_reg = SE3(SO3(), Vec3(0, 0, 0.1)) * T;
  double correction = 0;
  const std::vector<DeformationConstraint> c =
      LocalLoopConstraints(active, inactive, T, T_reg, 100, 10, &correction);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c[0].type, DeformationConstraint::Type::kPoint);
  EXPECT_LT((c[0].source - T * Vec3(0.1, 0.2, 2.0)).norm(), 1e-6);
  EXPECT_LT((c[0].target - T_reg * Vec3(0.1, 0.2, 2.0)).norm(), 1e-6);
  EXPECT_EQ(c[0].source_time, 100);
  EXPECT_EQ(c[1].type, DeformationConstraint::Type::kPin);
  EXPECT_LT((c[1].source - T * Vec3(0.1, 0.2, 2.1)).norm(), 1e-6);
  EXPECT_EQ(c[1].source_time, 7);
  EXPECT_NEAR(correction, 0.1, 1e-6);
}

TEST(LocalLoop, PredictionAsInputAndReactivation) {
  const geometry::PinholeCamera cam(40, 20, 30, 30, 19.5, 9.5);
  SurfelMap map;
  Surfel s;
  s.position = Eigen::Vector3f(0, 0, 2);
  s.t = 3;
  const SurfelHandle h = map.Add(s);
  ModelPrediction p = EmptyPrediction(40, 20);
  SetPixel(&p, 10, 10, {0.0f, 0.0f, 2.0f}, 3, h);
  SetPixel(&p, 11, 10, {0.0f, 0.0f, 2.0f}, 3, h);  // the same surfel twice
  const InputFrame in = PredictionAsInput(p, cam, PreprocessOptions{});
  EXPECT_FLOAT_EQ(in.depth.at<float>(10, 10), 2.0f);
  EXPECT_FLOAT_EQ(in.depth.at<float>(0, 0), 0.0f);
  EXPECT_EQ(ReactivateSeen(p, 50, &map), 1u);
  EXPECT_EQ(map.Get(h).t, 50);
}

// A room seen, left (its surfels go inactive), and seen again from a pose `offset_m` off along the
// view: the frame fused there makes a displaced active copy of the wall, and on the next frame the
// local loop registers that copy against the old wall.
struct Revisit {
  LocalLoopResult loop;
  SE3 T_world_cam;
  double copy_error_before = 0, copy_error_after = 0;  // mean distance of the copy to the room
};

double MeanDistanceOfSurfelsSince(const SurfelMap& map, const testing::BoxRoom& room, int t0) {
  double sum = 0;
  size_t n = 0;
  map.ForEach([&](const Surfel& s) {
    if (s.t0 < t0) return;
    sum += room.Distance(s.position.cast<double>());
    ++n;
  });
  return n == 0 ? 0.0 : sum / static_cast<double>(n);
}

Revisit RunRevisit(double offset_m, bool enabled) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(160, 120, 80, 80, 79.5, 59.5);
  DenseSlamOptions opts;
  opts.preprocess.bilateral_radius = 0;
  opts.map.time_window = 3;
  opts.skip_repeated_depth = false;  // the same views again on purpose
  opts.local_loop.enabled = enabled;
  DenseSlam slam(cam, opts);
  const SE3 home(SO3::Exp(Vec3(0.02, 0.05, 0)), Vec3(0.2, -0.1, 0.5));
  const SE3 away = home * SE3(SO3::Exp(Vec3(0, M_PI, 0)), Vec3::Zero());
  cv::Mat depth, bgr;
  for (int k = 0; k < 10; ++k) {  // 4 frames at home, 6 facing away (home goes inactive)
    const SE3& T = k < 4 ? home : away;
    room.Render(cam, T, &depth, &bgr);
    EXPECT_TRUE(slam.Process(bgr, depth, T, /*track=*/false).fused) << k;
  }
  // Back home, believed `offset_m` further along the view than it is.
  const SE3 believed = home * SE3(SO3(), Vec3(0, 0, offset_m));
  room.Render(cam, home, &depth, &bgr);
  slam.Process(bgr, depth, believed, /*track=*/false);  // fuses the displaced copy
  Revisit out;
  out.copy_error_before = MeanDistanceOfSurfelsSince(slam.map(), room, 10);
  const DenseFrameResult r = slam.Process(bgr, depth, believed, /*track=*/false);
  out.loop = r.local_loop;
  out.T_world_cam = r.T_world_cam;
  out.copy_error_after = MeanDistanceOfSurfelsSince(slam.map(), room, 10);
  return out;
}

TEST(LocalLoop, BendsADisplacedSecondPassOntoTheFirst) {
  const Revisit r = RunRevisit(0.04, true);
  ASSERT_EQ(r.loop.outcome, LocalLoopOutcome::kDeformed)
      << LocalLoopOutcomeName(r.loop.outcome) << ": " << r.loop.detail;
  EXPECT_GT(r.loop.inactive_coverage, 0.5);
  EXPECT_GT(r.loop.constraints, 20u);
  EXPECT_NEAR(r.loop.correction_m, 0.04, 0.01);
  EXPECT_GT(r.loop.reactivated, 0u);
  // The registered pose is the true one (home), not the believed one, and the copy moved onto
  // the room's walls.
  const SE3 home(SO3::Exp(Vec3(0.02, 0.05, 0)), Vec3(0.2, -0.1, 0.5));
  EXPECT_LT((r.T_world_cam.Translation() - home.Translation()).norm(), 0.01);
  EXPECT_GT(r.copy_error_before, 0.02);
  EXPECT_LT(r.copy_error_after, 0.5 * r.copy_error_before);
}

TEST(LocalLoop, AgreeingPassesAreReactivatedNotBent) {
  const Revisit r = RunRevisit(0.002, true);
  ASSERT_EQ(r.loop.outcome, LocalLoopOutcome::kAligned)
      << LocalLoopOutcomeName(r.loop.outcome) << ": " << r.loop.detail;
  EXPECT_GT(r.loop.reactivated, 0u);
  EXPECT_LT(r.loop.correction_m, 0.01);
}

TEST(LocalLoop, OffByDefault) {
  EXPECT_FALSE(DenseSlamOptions{}.local_loop.enabled);
  const Revisit r = RunRevisit(0.04, false);
  EXPECT_EQ(r.loop.outcome, LocalLoopOutcome::kNotTried);
  EXPECT_GT(r.copy_error_after, 0.8 * r.copy_error_before);  // the copy stays displaced
}

}  // namespace
}  // namespace hsdslam::dense
