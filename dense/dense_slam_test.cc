#include "dense/dense_slam.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <limits>
#include <optional>
#include <vector>

#include "dense/test_scene.h"
#include "geometry/umeyama.h"
#include "io/sequence.h"
#include "tests/testing.h"

namespace hsdslam::dense {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

SE3 PathPose(int k) {
  return SE3(SO3::Exp(Vec3(0.004 * k, 0.012 * k, -0.003 * k)),
             Vec3(0.015 * k, -0.006 * k, 0.02 * k));
}

TEST(DenseSlam, OptionsCheckCoversEveryPart) {
  DenseSlamOptions o;
  EXPECT_NO_THROW(o.Check());
  o.fusion.new_surfel_stride = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.tracker.w_rgb = -1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.preprocess.min_depth = -1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.map.c_stable = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.bootstrap_forward_step_m = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.max_frames_extrapolated = -1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  geometry::Distortion dist;
  dist.k1 = 0.2;
  EXPECT_THROW(DenseSlam(geometry::PinholeCamera(64, 48, 50, 50, 32, 24, dist)),
               std::invalid_argument);
}

// A synthetic sequence with exact depth; frames 5 (NaN depth) and 6 (no depth) must fail and must
// not touch the map; tracking resumes afterwards from the last good pose.
TEST(DenseSlam, TracksSyntheticSequenceAndNeverFusesFailedFrames) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(160, 120, 80, 80, 79.5, 59.5);
  DenseSlamOptions opts;
  opts.tracker.w_rgb = 0.1f;  // written with the photometric term (ElasticFusion's weight)
  // Exact depth needs no denoising; the bilateral filter would tilt the normals of the steep walls
  // at this low resolution by a few millimetres' worth of error.
  opts.preprocess.bilateral_radius = 0;
  DenseSlam slam(cam, opts);
  double max_err = 0.0;
  for (int k = 0; k < 12; ++k) {
    cv::Mat depth, bgr;
    room.Render(cam, PathPose(k), &depth, &bgr);
    if (k == 5) depth.setTo(std::numeric_limits<float>::quiet_NaN());
    if (k == 6) depth.setTo(0.0f);
    const size_t before = slam.map().size();
    const DenseFrameResult r = slam.Process(bgr, depth);
    if (k == 5 || k == 6) {
      EXPECT_FALSE(r.tracked) << k;
      EXPECT_FALSE(r.fused) << k;
      EXPECT_FALSE(r.failure.empty()) << k;
      EXPECT_EQ(slam.map().size(), before) << k;
      continue;
    }
    ASSERT_TRUE(r.tracked) << k << ": " << r.failure;
    EXPECT_TRUE(r.fused);
    const SE3 err = PathPose(k).Inverse() * r.T_world_cam;
    max_err = std::max(max_err, err.Translation().norm());
    EXPECT_GT(r.surfels, 0u);
  }
  EXPECT_LT(max_err, 0.002);
  std::printf("synthetic 12 frames: max position error %.2f mm, %zu surfels\n", 1e3 * max_err,
              slam.map().size());
}

// The prior: frames after the second start from the constant-velocity prediction; a repeated
// depth image gets the predicted pose and is neither tracked nor fused.
TEST(DenseSlam, VelocityPriorAndRepeatedDepthFrames) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(160, 120, 80, 80, 79.5, 59.5);
  DenseSlamOptions opts;
  opts.tracker.w_rgb = 0.1f;  // written with the photometric term (ElasticFusion's weight)
  opts.preprocess.bilateral_radius = 0;
  DenseSlam slam(cam, opts);
  cv::Mat depth, bgr, last_depth;
  for (int k = 0; k < 6; ++k) {
    room.Render(cam, PathPose(k), &depth, &bgr);
    if (k == 3) depth = last_depth.clone();  // the sensor repeated frame 2's depth
    const size_t before = slam.map().size();
    const DenseFrameResult r = slam.Process(bgr, depth);
    if (k == 0) {
      EXPECT_EQ(r.init, TrackingInit::kNone);
    } else if (k == 1) {
      EXPECT_EQ(r.init, TrackingInit::kPrevious);
    } else if (k == 3) {
      EXPECT_TRUE(r.repeated_depth);
      EXPECT_FALSE(r.tracked);
      EXPECT_FALSE(r.fused);
      EXPECT_EQ(slam.map().size(), before);
      // Predicted from frames 1 and 2: PathPose moves almost uniformly.
      const SE3 err = PathPose(k).Inverse() * r.T_world_cam;
      EXPECT_LT(err.Translation().norm(), 0.003);
      EXPECT_LT(err.Rotation().AngleRad(), 0.002);
    } else {
      EXPECT_EQ(r.init, TrackingInit::kVelocity) << k;
    }
    if (k != 3) {
      ASSERT_TRUE(r.tracked) << k << ": " << r.failure;
      EXPECT_FALSE(r.repeated_depth);
      EXPECT_LT((PathPose(k).Inverse() * r.T_world_cam).Translation().norm(), 0.002) << k;
    }
    last_depth = depth.clone();
  }
  // Off: the repeated depth is tracked (and pulls the pose towards the previous one).
  opts.skip_repeated_depth = false;
  DenseSlam plain(cam, opts);
  for (int k = 0; k < 4; ++k) {
    room.Render(cam, PathPose(k), &depth, &bgr);
    if (k == 3) depth = last_depth.clone();
    const DenseFrameResult r = plain.Process(bgr, depth);
    EXPECT_FALSE(r.repeated_depth);
    EXPECT_TRUE(r.tracked) << k;
    last_depth = depth.clone();
  }
}

// At driving speed without a known motion: the forward hypotheses find a 1.2 m step along the
// optical axis that tracking from the previous pose cannot.
TEST(DenseSlam, ForwardBootstrapFindsALargeFirstStep) {
  testing::BoxRoom room;
  room.half = {4.0, 3.0, 12.0};
  const geometry::PinholeCamera cam(320, 240, 160, 160, 159.5, 119.5);
  const SE3 T0(SO3(), Vec3(0.3, 0.2, -6.0));
  const SE3 T1 = T0 * SE3(SO3::Exp(Vec3(0.0, 0.01, 0.0)), Vec3(0.02, 0.0, 1.2));
  cv::Mat d0, c0, d1, c1;
  room.Render(cam, T0, &d0, &c0);
  room.Render(cam, T1, &d1, &c1);
  DenseSlamOptions opts;
  opts.preprocess.bilateral_radius = 0;
  opts.tracker.icp_max_dist_rel = 0.05f;
  // +-0.5..1.5 m is enough for this step; fewer hypotheses keep the sanitizer build fast.
  if (hsdslam::testing::kSanitizerBuild) opts.bootstrap_forward_steps = 3;
  DenseSlam slam(cam, opts);
  ASSERT_TRUE(slam.Process(c0, d0, T0).tracked);
  const DenseFrameResult r = slam.Process(c1, d1);
  ASSERT_TRUE(r.tracked) << r.failure;
  EXPECT_EQ(r.init, TrackingInit::kBootstrap);
  EXPECT_LT((T1.Inverse() * r.T_world_cam).Translation().norm(), 0.005);

  opts.bootstrap_forward_steps = 0;
  DenseSlam no_search(cam, opts);
  ASSERT_TRUE(no_search.Process(c0, d0, T0).tracked);
  const DenseFrameResult plain = no_search.Process(c1, d1);
  EXPECT_TRUE(!plain.tracked || (T1.Inverse() * plain.T_world_cam).Translation().norm() > 0.1);
}

// A patch of depth 6 cm too far (inside the 10 cm ICP gate) pulls the least-squares pose; the
// Huber-weighted ICP rows (TrackerOptions::icp_huber_sigma, at the default 5 mm noise) mostly
// ignore it.
TEST(DenseSlam, HuberIcpResistsOutliersInsideTheGate) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(320, 240, 160, 160, 159.5, 119.5);
  cv::Mat d0, c0, d1, c1;
  room.Render(cam, PathPose(0), &d0, &c0);
  room.Render(cam, PathPose(1), &d1, &c1);
  d1(cv::Rect(40, 20, 100, 80)) += 0.06f;
  auto error = [&](float huber_sigmas) {
    DenseSlamOptions opts;
    opts.preprocess.bilateral_radius = 0;
    opts.tracker.w_rgb = 0.0f;
    opts.tracker.icp_huber_sigma = huber_sigmas;
    DenseSlam slam(cam, opts);
    EXPECT_TRUE(slam.Process(c0, d0).tracked);
    const DenseFrameResult r = slam.Process(c1, d1);
    EXPECT_TRUE(r.tracked) << r.failure;
    return (PathPose(1).Inverse() * r.T_world_cam).Translation().norm();
  };
  const double ls = error(0.0f), huber = error(1.0f);
  std::printf("outlier patch: least squares %.2f mm, Huber 5 mm %.2f mm\n", 1e3 * ls, 1e3 * huber);
  EXPECT_LT(huber, 0.5 * ls);
  TrackerOptions bad;
  bad.icp_huber_sigma = -1.0f;
  EXPECT_THROW(bad.Check(), std::invalid_argument);
}

// The hybrid pipeline trusts its sparse pose: a frame whose alignment from the caller's pose fails
// is fused there when asked to, and dropped otherwise.
TEST(DenseSlam, FusesAtTheCallerPoseOnlyWhenAsked) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(160, 120, 80, 80, 79.5, 59.5);
  cv::Mat d0, c0, d1, c1;
  room.Render(cam, PathPose(0), &d0, &c0);
  room.Render(cam, PathPose(1), &d1, &c1);
  // Facing the other way: nothing the model predicts there matches the frame.
  const SE3 wrong = PathPose(1) * SE3(SO3::Exp(Vec3(0, M_PI, 0)), Vec3::Zero());
  for (const bool fuse : {false, true}) {
    DenseSlamOptions opts;
    opts.preprocess.bilateral_radius = 0;
    opts.fuse_at_caller_pose = fuse;
    DenseSlam slam(cam, opts);
    ASSERT_TRUE(slam.Process(c0, d0).fused);
    const size_t before = slam.map().size();
    const DenseFrameResult r = slam.Process(c1, d1, wrong);
    EXPECT_FALSE(r.tracked);
    EXPECT_EQ(r.fused, fuse);
    EXPECT_EQ(slam.map().size() > before, fuse);
    if (fuse) {
      EXPECT_LT((r.T_world_cam.Translation() - wrong.Translation()).norm(), 1e-9);
      EXPECT_EQ(slam.last_tracked_frame(), 1);
    }
  }
}

// A map continued after loading: frames without a pose wait (nothing fused), the first caller pose
// places the camera, later frames track against the loaded surfels (which the view reactivated
// after they had gone inactive); localising tracks the same frames and leaves the map as loaded.
TEST(DenseSlam, ContinuesFromALoadedMapOnceACallerPosePlacesIt) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(160, 120, 80, 80, 79.5, 59.5);
  DenseSlamOptions opts;
  opts.tracker.w_rgb = 0.1f;
  opts.preprocess.bilateral_radius = 0;
  DenseSlam first(cam, opts);
  for (int k = 0; k < 6; ++k) {
    cv::Mat depth, bgr;
    room.Render(cam, PathPose(k), &depth, &bgr);
    ASSERT_TRUE(first.Process(bgr, depth).tracked) << k;
  }
  // The saved clock is far ahead: every loaded surfel is inactive until the view reactivates it.
  const int now = first.frames() + opts.map.time_window + 5;
  for (const bool localize : {false, true}) {
    DenseSlam second(cam, opts);
    second.ContinueFrom(first.map(), now, localize);
    EXPECT_TRUE(second.awaiting_placement());
    cv::Mat depth, bgr;
    room.Render(cam, PathPose(3), &depth, &bgr);
    DenseFrameResult r = second.Process(bgr, depth);  // no pose: waits
    EXPECT_FALSE(r.tracked);
    EXPECT_FALSE(r.fused);
    EXPECT_EQ(r.frame, now);
    EXPECT_EQ(second.map().size(), first.map().size());
    for (int k = 3; k < 9; ++k) {
      room.Render(cam, PathPose(k), &depth, &bgr);
      // The caller's pose on the first placed frame only, 2 cm off; the rest track on their own.
      const std::optional<SE3> init =
          k == 3 ? std::optional<SE3>(PathPose(3) * SE3(SO3(), Vec3(0.02, 0, 0))) : std::nullopt;
      r = second.Process(bgr, depth, init);
      ASSERT_TRUE(r.tracked) << k << (localize ? " localize: " : ": ") << r.failure;
      EXPECT_EQ(r.fused, !localize) << k;
      EXPECT_LT((PathPose(k).Inverse() * r.T_world_cam).Translation().norm(), 0.003) << k;
    }
    EXPECT_FALSE(second.awaiting_placement());
    if (localize) {
      EXPECT_EQ(second.map().size(), first.map().size());
    }
    EXPECT_EQ(second.frames(), now + 7);
  }
  DenseSlam used(cam, opts);
  cv::Mat depth, bgr;
  room.Render(cam, PathPose(0), &depth, &bgr);
  used.Process(bgr, depth);
  EXPECT_THROW(used.ContinueFrom(first.map(), now, false), std::logic_error);
}

// A loop closure bends the map and the last pose together: after a graph that moves everything
// 0.5 m along x, the next frame tracks from its true pose moved likewise.
TEST(DenseSlam, DeformMovesTheMapAndTheLastPose) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(160, 120, 80, 80, 79.5, 59.5);
  DenseSlamOptions opts;
  opts.tracker.w_rgb = 0.1f;  // written with the photometric term (ElasticFusion's weight)
  opts.preprocess.bilateral_radius = 0;
  DenseSlam slam(cam, opts);
  for (int k = 0; k < 4; ++k) {
    cv::Mat depth, bgr;
    room.Render(cam, PathPose(k), &depth, &bgr);
    ASSERT_TRUE(slam.Process(bgr, depth).fused) << k;
  }
  DeformationGraphOptions go;
  go.node_every_n_surfels = 200;
  go.min_mean_error_before = 0.0;
  DeformationGraph graph(go);
  graph.SampleFromMap(slam.map());
  const Vec3 shift(0.5, 0, 0);
  std::vector<DeformationConstraint> constraints;
  size_t i = 0;
  std::vector<Vec3> before;
  slam.map().ForEach([&](const Surfel& s) {
    const Vec3 p = s.position.cast<double>();
    if (i++ % 50 == 0) constraints.push_back(DeformationConstraint::Point(p, s.t0, p + shift));
    before.push_back(p);
  });
  const DeformationResult result = graph.Optimize(constraints);
  ASSERT_TRUE(result.accepted) << result.reason;
  slam.Deform(graph);
  double mean_dx = 0.0;
  size_t n = 0;
  slam.map().ForEach([&](const Surfel& s) {
    mean_dx += s.position.x();
    ++n;
  });
  double mean_x0 = 0.0;
  for (const Vec3& p : before) mean_x0 += p.x();
  ASSERT_EQ(n, before.size());
  EXPECT_NEAR((mean_dx - mean_x0) / static_cast<double>(n), 0.5, 0.02);
  // The room did not move, so the next frame's true pose in the bent map is shifted by 0.5 m.
  cv::Mat depth, bgr;
  room.Render(cam, PathPose(4), &depth, &bgr);
  const SE3 T_bent = SE3(SO3(), shift) * PathPose(4);
  const DenseFrameResult r = slam.Process(bgr, depth, T_bent);
  ASSERT_TRUE(r.tracked) << r.failure;
  EXPECT_LT((r.T_world_cam.Translation() - T_bent.Translation()).norm(), 0.02);
}

TEST(DenseSlam, SameInputGivesSameOutput) {
  testing::BoxRoom room;
  const geometry::PinholeCamera cam(96, 72, 80, 80, 47.5, 35.5);
  auto run = [&] {
    DenseSlam slam(cam);
    std::vector<SE3> poses;
    for (int k = 0; k < 4; ++k) {
      cv::Mat depth, bgr;
      room.Render(cam, PathPose(k), &depth, &bgr);
      poses.push_back(slam.Process(bgr, depth).T_world_cam);
    }
    return std::make_pair(poses, slam.map().size());
  };
  const auto a = run(), b = run();
  EXPECT_EQ(a.second, b.second);
  for (size_t i = 0; i < a.first.size(); ++i) {
    EXPECT_EQ(a.first[i].Matrix(), b.first[i].Matrix()) << i;
  }
}

// Real data: the first 60 frames of the 7-Scenes sequence with its sensor depth (scaled down
// to keep the test fast; the full 600-frame run is measured with `hsdslam dense`, see
// docs/BENCHMARKS.md). Measured: ATE RMSE 0.0059 m; the bound leaves a margin.
TEST(DenseSlam, SevenScenesFirst60FramesAte) {
  const auto root = hsdslam::testing::SharedData("7scenes");
  HSDSLAM_REQUIRE_DATA(root);
  const auto seq = io::OpenSequence(root);
  const size_t frames = hsdslam::testing::kSanitizerBuild ? 12 : 60;
  const size_t n = std::min<size_t>(frames, seq->NumFrames());
  DenseSlam slam(seq->Camera());
  std::vector<Vec3> est, gt;
  int failed = 0;
  for (size_t i = 0; i < n; ++i) {
    const io::Frame f = seq->LoadFrame(i);
    const DenseFrameResult r = slam.Process(f.color.empty() ? f.gray : f.color, f.depth);
    failed += !r.tracked;
    ASSERT_TRUE(f.T_world_cam.has_value());
    est.push_back(r.T_world_cam.Translation());
    gt.push_back(f.T_world_cam->Translation());
  }
  const geometry::AlignmentResult al = geometry::UmeyamaAlign(est, gt, false);
  std::printf("7-Scenes frames 0-%zu: ATE RMSE %.4f m, %d failed frames, %zu surfels\n", n - 1,
              al.rmse, failed, slam.map().size());
  EXPECT_LT(al.rmse, 0.015);
  EXPECT_EQ(failed, 0);
}

// Only the placeholders take the depth source's model; what a user set stays.
TEST(DenseSlamOptions, ResolveDepthNoiseFillsOnlyPlaceholders) {
  DenseSlamOptions o;
  MarkDepthNoiseFromSource(&o);
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o.tracker.noise = io::DepthNoiseModel::Constant(0.02);
  const io::DepthNoiseModel relative = io::DepthNoiseModel::Relative(0.05);
  ResolveDepthNoise(relative, &o);
  EXPECT_EQ(o.fusion.noise.kind, io::DepthNoiseKind::kRelative);
  EXPECT_EQ(o.tracker.noise.kind, io::DepthNoiseKind::kConstant);
  EXPECT_EQ(o.map.c_stable, DefaultStableConfidence(relative));
  EXPECT_EQ(o.preprocess.max_depth, 40.0f);  // network depth: the paper's KITTI cut-off
  EXPECT_EQ(o.prediction_max_depth, 40.0f);
  EXPECT_NO_THROW(o.Check());
  o.map.c_stable = 4.0f;
  ResolveDepthNoise(io::DepthNoiseModel::Exact(), &o);
  EXPECT_EQ(o.map.c_stable, 4.0f);
  EXPECT_EQ(o.preprocess.max_depth, 40.0f);  // set: kept
  DenseSlamOptions exact;
  MarkDepthNoiseFromSource(&exact);
  ResolveDepthNoise(io::DepthNoiseModel::Exact(), &exact);
  EXPECT_EQ(exact.preprocess.max_depth, 80.0f);
  EXPECT_EQ(exact.stable_tracking_coverage, 0.0f);  // exact depth: track against all surfels
  EXPECT_EQ(o.stable_tracking_coverage, 0.5f);
  EXPECT_EQ(o.fusion.noise.kind, io::DepthNoiseKind::kRelative);
}

}  // namespace
}  // namespace hsdslam::dense
