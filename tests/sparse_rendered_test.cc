// System test on a sequence the project renders itself: the sparse RGB-D tracker fed with the
// exact rendered depth must keep its ATE below 0.5 % of the driven path (issue 4).
#include <cstdio>
#include <memory>
#include <vector>

#include <gtest/gtest.h>

#include "geometry/umeyama.h"
#include "io/sequence.h"
#include "sparse/sparse_slam.h"
#include "synth/synth.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

TEST(SparseOnRenderedDrive, ExactDepthKeepsAteBelowHalfAPercentOfThePath) {
  synth::SynthOptions so;
  so.preset = synth::Preset::kShort;
  so.frames = testing::kSanitizerBuild ? 25 : 80;
  so.width = 620;
  so.height = 188;
  so.lidar = false;
  so.Check();
  // Through the files, as a user runs it: render, then read back with the KITTI reader.
  const auto dir = testing::TempDir("drive");
  synth::WriteSynthSequence(dir, so);
  const std::unique_ptr<io::Sequence> seq = io::OpenSequence(dir);
  const size_t n = seq->NumFrames();
  std::vector<io::Frame> frames;
  for (size_t i = 0; i < n; ++i) frames.push_back(seq->LoadFrame(i));

  sparse::SparseSlamOptions options;
  std::vector<cv::Mat> vocab_images;  // the first frames of the run, as `hsdslam sparse` does
  for (size_t i = 0; i < n && vocab_images.size() < 20; ++i) vocab_images.push_back(frames[i].gray);
  const sparse::OrbExtractor extractor(options.orb);
  auto vocabulary = std::make_shared<const sparse::Vocabulary>(
      sparse::TrainFromImages(vocab_images, extractor, sparse::VocabularyOptions{}));
  // The rig baseline sets bf and so the close/far split (ThDepth x b), as in `hsdslam sparse`.
  sparse::SparseSlam slam(seq->Camera(), seq->Baseline(), vocabulary, options);

  size_t ok = 0;
  for (size_t i = 0; i < n; ++i) {
    const sparse::FrameResult r =
        slam.ProcessFrame(frames[i].gray, frames[i].depth, i, frames[i].timestamp);
    ok += r.state == sparse::TrackingState::kOk;
  }
  slam.Finish();

  std::vector<geometry::Vec3> est, gt;
  double path = 0.0;
  for (const sparse::TrajectoryEntry& e : slam.Trajectory()) {
    est.push_back(e.T_world_cam.Translation());
    gt.push_back(frames[e.index].T_world_cam->Translation());
    if (gt.size() > 1) path += (gt.back() - gt[gt.size() - 2]).norm();
  }
  ASSERT_EQ(est.size(), n);
  const geometry::AlignmentResult ate = geometry::UmeyamaAlign(est, gt, /*with_scale=*/false);
  std::printf("rendered drive: %zu frames, %.1f m, ATE RMSE %.3f m (%.3f %% of the path), %zu OK\n",
              n, path, ate.rmse, 100.0 * ate.rmse / path, ok);
  EXPECT_EQ(ok, n);
  EXPECT_GT(path, 20.0);
  EXPECT_LT(ate.rmse, 0.005 * path);
}

}  // namespace
}  // namespace hsdslam
