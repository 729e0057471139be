#include "sparse/sparse_slam.h"

#include <gtest/gtest.h>

#include "geometry/umeyama.h"
#include "io/sequence.h"
#include "tests/testing.h"

namespace hsdslam::sparse {
namespace {

const char* kTum = "tum-rgbd/rgbd_dataset_freiburg1_xyz_first37";
const char* kSevenScenes = "7scenes";

std::shared_ptr<const Vocabulary> TrainVocabulary(const io::Sequence& seq, size_t n,
                                                  const SparseSlamOptions& o) {
  std::vector<cv::Mat> grays;
  for (size_t i = 0; i < std::min(n, seq.NumFrames()); ++i) grays.push_back(seq.LoadFrame(i).gray);
  const OrbExtractor extractor(o.orb);
  return std::make_shared<Vocabulary>(TrainFromImages(grays, extractor, VocabularyOptions{}));
}

// ATE RMSE (SE3 alignment) of a trajectory against the sequence's ground truth.
double Ate(const io::Sequence& seq, const std::vector<TrajectoryEntry>& traj) {
  std::vector<geometry::Vec3> est, gt;
  for (const auto& e : traj) {
    if (auto g = seq.GroundTruth(e.index)) {
      est.push_back(e.T_world_cam.Translation());
      gt.push_back(g->Translation());
    }
  }
  return geometry::UmeyamaAlign(est, gt, false).rmse;
}

struct RunResult {
  std::vector<FrameResult> frames;
  std::vector<TrajectoryEntry> trajectory;
  std::vector<KeyFramePose> keyframes;
  double ate = 0;
};

RunResult RunSlam(const io::Sequence& seq, size_t n, const SparseSlamOptions& o,
                  std::shared_ptr<const Vocabulary> vocab) {
  SparseSlam slam(seq.Camera(), seq.Baseline(), std::move(vocab), o);
  RunResult r;
  for (size_t i = 0; i < std::min(n, seq.NumFrames()); ++i) {
    const io::Frame f = seq.LoadFrame(i);
    r.frames.push_back(slam.ProcessFrame(f.gray, f.depth, i, f.timestamp));
  }
  slam.Finish();
  r.trajectory = slam.Trajectory();
  r.keyframes = slam.KeyFramePoses();
  r.ate = Ate(seq, r.trajectory);
  return r;
}

TEST(SparseSlam, OptionsAreChecked) {
  SparseSlamOptions o;
  o.th_depth = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = SparseSlamOptions{};
  o.tracking.fps = -1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = SparseSlamOptions{};
  o.mapping.redundancy_ratio = 2;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = SparseSlamOptions{};
  o.ba_lag_frames = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = SparseSlamOptions{};
  o.mapping.staged = true;  // follows ba_lag_frames
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = SparseSlamOptions{};
  o.loops.deterministic = false;  // contradicts deterministic = true
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o.deterministic = false;
  EXPECT_NO_THROW(o.Check());
  o = SparseSlamOptions{};
  o.mapping.ba.max_keyframes = 1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  LocalMappingOptions lm;
  lm.staged = true;
  lm.ba.max_time_s = 0.05;  // a wall-clock budget cannot be reproducible
  EXPECT_THROW(lm.Check(), std::invalid_argument);
  EXPECT_THROW(SparseSlam(geometry::PinholeCamera(640, 480, 500, 500, 320, 240), 0.08,
                          std::make_shared<Vocabulary>(), SparseSlamOptions{}),
               std::invalid_argument);
}

TEST(SparseSlam, TumFr1XyzTracksEveryFrame) {
  const auto path = testing::SharedData(kTum);
  HSDSLAM_REQUIRE_DATA(path);
  const auto seq = io::OpenSequence(path);
  SparseSlamOptions o;  // deterministic by default
  const RunResult r = RunSlam(*seq, 37, o, TrainVocabulary(*seq, 20, o));
  ASSERT_EQ(r.frames.size(), 37u);
  for (const auto& f : r.frames) {
    EXPECT_EQ(f.state, TrackingState::kOk) << "frame " << f.index;
    EXPECT_TRUE(f.T_world_cam.has_value());
    EXPECT_GE(f.inliers, 30);
  }
  EXPECT_TRUE(r.frames[0].keyframe);
  ASSERT_EQ(r.trajectory.size(), 37u);
  for (size_t i = 0; i < 37; ++i) EXPECT_EQ(r.trajectory[i].index, i);
  // The world is the first camera.
  EXPECT_LT(r.keyframes.front().T_world_cam.Translation().norm(), 1e-12);
  EXPECT_LT(r.ate, 0.02);  // measured 0.0055 m
}

TEST(SparseSlam, DeterministicModeIsReproducible) {
  const auto path = testing::SharedData(kTum);
  HSDSLAM_REQUIRE_DATA(path);
  const auto seq = io::OpenSequence(path);
  SparseSlamOptions o;  // deterministic by default
  const auto vocab = TrainVocabulary(*seq, 10, o);
  const RunResult a = RunSlam(*seq, 25, o, vocab);
  const RunResult b = RunSlam(*seq, 25, o, vocab);
  ASSERT_EQ(a.trajectory.size(), b.trajectory.size());
  for (size_t i = 0; i < a.trajectory.size(); ++i) {
    EXPECT_EQ(a.trajectory[i].T_world_cam.Matrix(), b.trajectory[i].T_world_cam.Matrix());
  }
  ASSERT_EQ(a.keyframes.size(), b.keyframes.size());
  for (size_t i = 0; i < a.frames.size(); ++i) EXPECT_EQ(a.frames[i].inliers, b.frames[i].inliers);
}

TEST(SparseSlam, SevenScenesPrefix) {
  const auto path = testing::SharedData(kSevenScenes);
  HSDSLAM_REQUIRE_DATA(path);
  const auto seq = io::OpenSequence(path);
  SparseSlamOptions o;  // deterministic by default
  const RunResult r = RunSlam(*seq, 120, o, TrainVocabulary(*seq, 20, o));
  for (const auto& f : r.frames) EXPECT_EQ(f.state, TrackingState::kOk) << "frame " << f.index;
  EXPECT_EQ(r.trajectory.size(), 120u);
  EXPECT_LT(r.ate, 0.03) << "ATE " << r.ate;
}

// Black frames, missing depth, wrong-size depth and repeated timestamps: warnings, lost
// frames and relocalisation, but no crash and no pose for what cannot be tracked.
TEST(SparseSlam, BadInputDegradesGracefully) {
  const auto path = testing::SharedData(kTum);
  HSDSLAM_REQUIRE_DATA(path);
  const auto seq = io::OpenSequence(path);
  SparseSlamOptions o;  // deterministic by default
  SparseSlam slam(seq->Camera(), seq->Baseline(), TrainVocabulary(*seq, 10, o), o);
  std::vector<FrameResult> results;
  double last_t = 0;
  for (size_t i = 0; i < 30; ++i) {
    io::Frame f = seq->LoadFrame(i);
    cv::Mat gray = f.gray, depth = f.depth;
    double t = f.timestamp;
    if (i == 10 || i == 11) gray = cv::Mat::zeros(gray.size(), CV_8UC1);  // black
    if (i == 12) gray = cv::Mat(gray.size(), CV_8UC1, cv::Scalar(255));   // saturated
    if (i == 14) depth = cv::Mat();                                       // no depth
    if (i == 16) depth = cv::Mat(10, 10, CV_32FC1, 1.0f);                 // wrong size
    if (i == 18) t = last_t;                                              // repeated
    last_t = t;
    results.push_back(slam.ProcessFrame(gray, depth, i, t));
  }
  slam.Finish();
  for (size_t i : {10u, 11u, 12u}) {
    EXPECT_NE(results[i].state, TrackingState::kOk) << i;
    EXPECT_FALSE(results[i].T_world_cam.has_value());
    EXPECT_FALSE(results[i].warnings.empty());
  }
  EXPECT_FALSE(results[14].warnings.empty());
  EXPECT_FALSE(results[16].warnings.empty());
  EXPECT_FALSE(results[18].warnings.empty());
  // Relocalised after the black frames, and tracking the rest.
  for (size_t i = 13; i < 30; ++i) EXPECT_EQ(results[i].state, TrackingState::kOk) << i;
  const auto traj = slam.Trajectory();
  ASSERT_EQ(traj.size(), 30u);
  EXPECT_FALSE(traj[10].tracked);
  EXPECT_TRUE(traj[13].tracked);
  EXPECT_LT(Ate(*seq, traj), 0.03);
  // A frame of the wrong size is a caller error.
  EXPECT_THROW(slam.ProcessFrame(cv::Mat::zeros(100, 100, CV_8UC1), cv::Mat(), 30, 99.0),
               std::invalid_argument);
}

// The default mode runs local mapping in its own thread; the result must not depend on that
// thread's timing, so it equals a run with local mapping inside the frame loop.
TEST(SparseSlam, DeterministicModeMatchesSynchronousMapping) {
  const auto path = testing::SharedData(kTum);
  HSDSLAM_REQUIRE_DATA(path);
  const auto seq = io::OpenSequence(path);
  SparseSlamOptions threaded;
  threaded.ba_lag_frames = 1;  // the whole of local mapping before the next frame
  SparseSlamOptions synchronous;
  synchronous.mapping.synchronous = true;
  const auto vocab = TrainVocabulary(*seq, 10, threaded);
  const RunResult a = RunSlam(*seq, 25, threaded, vocab);
  const RunResult b = RunSlam(*seq, 25, synchronous, vocab);
  ASSERT_EQ(a.trajectory.size(), b.trajectory.size());
  for (size_t i = 0; i < a.trajectory.size(); ++i) {
    EXPECT_EQ(a.trajectory[i].T_world_cam.Matrix(), b.trajectory[i].T_world_cam.Matrix()) << i;
  }
  ASSERT_EQ(a.keyframes.size(), b.keyframes.size());
}

// Staged mode (ba_lag_frames > 1): tracking overlaps the local BA's solve, and the BA is written
// back at a fixed frame, so two runs agree bit for bit whatever the timing; and the result differs
// from the lag-1 schedule (the overlap is real: the next frame is tracked before the write-back).
TEST(SparseSlam, StagedLocalBAIsReproducible) {
  const auto path = testing::SharedData(kTum);
  HSDSLAM_REQUIRE_DATA(path);
  const auto seq = io::OpenSequence(path);
  SparseSlamOptions staged;
  staged.ba_lag_frames = 3;
  const auto vocab = TrainVocabulary(*seq, 10, staged);
  const RunResult a = RunSlam(*seq, 37, staged, vocab);
  const RunResult b = RunSlam(*seq, 37, staged, vocab);
  ASSERT_EQ(a.trajectory.size(), b.trajectory.size());
  for (size_t i = 0; i < a.trajectory.size(); ++i) {
    EXPECT_EQ(a.trajectory[i].T_world_cam.Matrix(), b.trajectory[i].T_world_cam.Matrix()) << i;
  }
  for (const auto& f : a.frames) EXPECT_EQ(f.state, TrackingState::kOk) << "frame " << f.index;
  EXPECT_LT(a.ate, 0.02);
  SparseSlamOptions lag1;
  lag1.ba_lag_frames = 1;
  const RunResult c = RunSlam(*seq, 37, lag1, vocab);
  bool differs = c.trajectory.size() != a.trajectory.size();
  for (size_t i = 0; !differs && i < a.trajectory.size(); ++i) {
    differs = a.trajectory[i].T_world_cam.Matrix() != c.trajectory[i].T_world_cam.Matrix();
  }
  EXPECT_TRUE(differs);
}

TEST(SparseSlam, FreeRunningModeTracks) {
  const auto path = testing::SharedData(kTum);
  HSDSLAM_REQUIRE_DATA(path);
  const auto seq = io::OpenSequence(path);
  SparseSlamOptions o;
  o.deterministic = false;  // tracking and local mapping race, as in ORB-SLAM
  const RunResult r = RunSlam(*seq, 37, o, TrainVocabulary(*seq, 10, o));
  for (const auto& f : r.frames) EXPECT_EQ(f.state, TrackingState::kOk) << "frame " << f.index;
  EXPECT_LT(r.ate, 0.02);
}

}  // namespace
}  // namespace hsdslam::sparse
