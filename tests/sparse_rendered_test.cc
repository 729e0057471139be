// System tests on a sequence the project renders itself, fed with the exact rendered depth: the
// sparse RGB-D tracker must keep its ATE below 0.5 % of the driven path (issue 4), and with the
// depth trusted as exact (SparseSlamOptions::depth_weight) its scale must be right to a few 0.1 %
// (issue 5: an SE3 loop correction cannot remove a scale error).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <vector>

#include "geometry/umeyama.h"
#include "io/sequence.h"
#include "sparse/sparse_slam.h"
#include "synth/synth.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

struct RunResult {
  size_t frames = 0, ok = 0;
  double path_m = 0.0;
  double ate_se3_m = 0.0;
  double sim3_scale = 1.0;    // Umeyama scale that maps the estimate onto the ground truth
  double length_ratio = 1.0;  // estimated path length / ground-truth path length
};

// Renders the drive into the running test's scratch folder and tracks it. Through the files, as a
// user runs it: render, then read back with the KITTI reader.
RunResult RenderAndRun(const sparse::SparseSlamOptions& options) {
  synth::SynthOptions so;
  so.preset = synth::Preset::kShort;
  so.frames = testing::kSanitizerBuild ? 25 : 80;
  so.width = 620;
  so.height = 188;
  so.lidar = false;
  so.Check();
  const std::filesystem::path dir = testing::TempDir("drive");
  synth::WriteSynthSequence(dir, so);
  const std::unique_ptr<io::Sequence> seq = io::OpenSequence(dir);
  const size_t n = seq->NumFrames();
  std::vector<io::Frame> frames;
  for (size_t i = 0; i < n; ++i) frames.push_back(seq->LoadFrame(i));
  std::vector<cv::Mat> vocab_images;  // the first frames of the run, as `hsdslam sparse` does
  for (size_t i = 0; i < n && vocab_images.size() < 20; ++i) {
    vocab_images.push_back(frames[i].gray);
  }
  const sparse::OrbExtractor extractor(options.orb);
  auto vocabulary = std::make_shared<const sparse::Vocabulary>(
      sparse::TrainFromImages(vocab_images, extractor, sparse::VocabularyOptions{}));
  // The rig baseline sets bf and so the close/far split (ThDepth x b), as in `hsdslam sparse`.
  sparse::SparseSlam slam(seq->Camera(), seq->Baseline(), vocabulary, options);
  RunResult r;
  r.frames = n;
  for (size_t i = 0; i < n; ++i) {
    const sparse::FrameResult f =
        slam.ProcessFrame(frames[i].gray, frames[i].depth, i, frames[i].timestamp);
    r.ok += f.state == sparse::TrackingState::kOk;
  }
  slam.Finish();
  std::vector<geometry::Vec3> est, gt;
  double est_path = 0.0;
  for (const sparse::TrajectoryEntry& e : slam.Trajectory()) {
    est.push_back(e.T_world_cam.Translation());
    gt.push_back(frames[e.index].T_world_cam->Translation());
    if (gt.size() > 1) {
      r.path_m += (gt.back() - gt[gt.size() - 2]).norm();
      est_path += (est.back() - est[est.size() - 2]).norm();
    }
  }
  EXPECT_EQ(est.size(), n);
  if (est.size() < 3) return r;
  r.ate_se3_m = geometry::UmeyamaAlign(est, gt, /*with_scale=*/false).rmse;
  r.sim3_scale = geometry::UmeyamaAlign(est, gt, /*with_scale=*/true).T_dst_src.Scale();
  r.length_ratio = est_path / r.path_m;
  std::printf(
      "rendered drive, depth_weight %.0f: %zu frames, %.1f m, ATE RMSE %.3f m (%.3f %% of the "
      "path), Sim3 scale %.4f, length ratio %.4f, %zu OK\n",
      options.depth_weight, n, r.path_m, r.ate_se3_m, 100.0 * r.ate_se3_m / r.path_m, r.sim3_scale,
      r.length_ratio, r.ok);
  return r;
}

TEST(SparseOnRenderedDrive, ExactDepthKeepsAteBelowHalfAPercentOfThePath) {
  const RunResult r = RenderAndRun(sparse::SparseSlamOptions{});
  EXPECT_EQ(r.ok, r.frames);
  EXPECT_GT(r.path_m, 20.0);
  EXPECT_LT(r.ate_se3_m, 0.005 * r.path_m);
}

TEST(SparseOnRenderedDrive, TrustingExactDepthKeepsTheScale) {
  sparse::SparseSlamOptions options;
  options.depth_weight = 10.0;  // what `hsdslam sparse --depth gt` uses
  const RunResult r = RenderAndRun(options);
  EXPECT_EQ(r.ok, r.frames);
  EXPECT_NEAR(r.length_ratio, 1.0, 0.004);
  EXPECT_NEAR(r.sim3_scale, 1.0, 0.004);
  EXPECT_LT(r.ate_se3_m, 0.003 * r.path_m);
}

TEST(SparseSlamOptions, RejectsANonPositiveDepthWeight) {
  sparse::SparseSlamOptions options;
  options.depth_weight = 0.0;
  EXPECT_THROW(options.Check(), std::invalid_argument);
  options.depth_weight = std::nan("");
  EXPECT_THROW(options.Check(), std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam
