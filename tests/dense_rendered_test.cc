// Dense-only tracking on a drive the project renders itself (exact depth, ~1.3 m between frames):
// the constant-velocity prior (with the forward bootstrap on the second frame) tracks it; from
// the previous pose (ElasticFusion's start) it cannot (issue 6).
#include <cstdio>
#include <vector>

#include <gtest/gtest.h>

#include "dense/dense_slam.h"
#include "synth/synth.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

struct DriveResult {
  size_t tracked = 0;
  double path = 0.0;
  double end_error = 0.0;       // position of the last frame, metres
  double max_step_error = 0.0;  // of the frame-to-frame translation, metres
};

DriveResult RunDrive(const synth::SynthScene& scene, const std::vector<synth::SynthFrame>& frames,
                     bool velocity_prior) {
  dense::DenseSlamOptions o;
  o.constant_velocity_prior = velocity_prior;
  o.tracker.icp_max_dist_rel = 0.05f;  // the outdoor gate of `hsdslam dense --icp-dist-rel`
  dense::DenseSlam slam(scene.Camera(), o);
  DriveResult out;
  geometry::SE3 prev_est, prev_gt;
  for (size_t i = 0; i < frames.size(); ++i) {
    const synth::SynthFrame& f = frames[i];
    const dense::DenseFrameResult r = slam.Process(f.left_bgr, f.depth);
    out.tracked += r.tracked;
    if (i > 0) {
      const geometry::SE3 step_est = prev_est.Inverse() * r.T_world_cam;
      const geometry::SE3 step_gt = prev_gt.Inverse() * f.T_world_cam;
      out.max_step_error =
          std::max(out.max_step_error, (step_est.Translation() - step_gt.Translation()).norm());
      out.path += step_gt.Translation().norm();
    }
    prev_est = r.T_world_cam;
    prev_gt = f.T_world_cam;
  }
  // The first frame is at the identity in both.
  out.end_error = (prev_est.Translation() - prev_gt.Translation()).norm();
  return out;
}

TEST(DenseOnRenderedDrive, VelocityPriorTracksDrivingSpeed) {
  synth::SynthOptions so;
  so.preset = synth::Preset::kStreet;
  so.frames = 40;
  so.width = 620;
  so.height = 188;
  so.lidar = false;
  so.Check();
  const synth::SynthScene scene(so);
  const size_t n = testing::kSanitizerBuild ? 5 : 12;
  std::vector<synth::SynthFrame> frames;
  for (size_t i = 0; i < n; ++i) {
    frames.push_back(scene.RenderFrame(i, /*with_right=*/false, /*with_lidar=*/false));
  }
  ASSERT_TRUE(frames[0].T_world_cam.Translation().norm() < 1e-9);

  const DriveResult with = RunDrive(scene, frames, true);
  std::printf(
      "rendered drive, %zu frames, %.1f m: prior %zu tracked, end error %.4f m, worst step "
      "error %.4f m\n",
      n, with.path, with.tracked, with.end_error, with.max_step_error);
  EXPECT_GT(with.path, 1.0 * (n - 1));  // driving speed: more than 1 m per frame
  EXPECT_EQ(with.tracked, n);
  EXPECT_LT(with.max_step_error, 0.02);
  EXPECT_LT(with.end_error, 0.01 * with.path);

  const DriveResult without = RunDrive(scene, frames, false);
  std::printf("  from the previous pose: %zu tracked, end error %.3f m\n", without.tracked,
              without.end_error);
  EXPECT_GT(without.end_error, 0.2 * without.path);
}

}  // namespace
}  // namespace hsdslam
