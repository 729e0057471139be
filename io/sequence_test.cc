#include "io/sequence.h"

#include <gtest/gtest.h>

#include "io/error.h"
#include "io/testing_datasets.h"
#include "tests/testing.h"

namespace hsdslam::io {
namespace {

using hsdslam::testing::IoErrorOf;

namespace fs = std::filesystem;

// Ground truth on a 3-4-5 path with a gap: frames without a pose are skipped, not zero.
class FakeSequence : public Sequence {
 public:
  std::string Format() const override { return "fake"; }
  fs::path Root() const override { return "/fake"; }
  size_t NumFrames() const override { return 4; }
  Frame LoadFrame(size_t) const override { return {}; }
  double Timestamp(size_t i) const override { return static_cast<double>(i); }
  std::string FrameName(size_t i) const override { return std::to_string(i); }
  geometry::PinholeCamera Camera() const override { return {}; }
  double RateHz() const override { return 1.0; }
  std::vector<Channel> Channels() const override {
    return {Channel::kColor, Channel::kGroundTruth};
  }
  std::optional<geometry::SE3> GroundTruth(size_t i) const override {
    if (i == 2) return std::nullopt;
    const geometry::Vec3 t[] = {{0, 0, 0}, {3, 0, 0}, {0, 0, 0}, {3, 4, 0}};
    return geometry::SE3(geometry::SO3(), t[i]);
  }
};

TEST(Sequence, ChannelNames) {
  EXPECT_EQ(ChannelName(Channel::kColor), "color");
  EXPECT_EQ(ChannelName(Channel::kRight), "right");
  EXPECT_EQ(ChannelName(Channel::kDepth), "depth");
  EXPECT_EQ(ChannelName(Channel::kLidar), "lidar");
  EXPECT_EQ(ChannelName(Channel::kGroundTruth), "ground_truth");
  EXPECT_EQ(ChannelName(Channel::kGroundTruthDepth), "ground_truth_depth");
}

TEST(Sequence, HasAndPathLength) {
  const FakeSequence seq;
  EXPECT_TRUE(seq.Has(Channel::kGroundTruth));
  EXPECT_FALSE(seq.Has(Channel::kDepth));
  EXPECT_DOUBLE_EQ(GroundTruthPathLength(seq), 3.0 + 4.0);
}

TEST(Sequence, OpenSequenceDetectsSyntheticFolders) {
  const fs::path tum = hsdslam::testing::TempDir("tum");
  testing::WriteTumDataset(tum, 2);
  EXPECT_EQ(OpenSequence(tum)->Format(), "tum-rgbd");
  const fs::path scenes = hsdslam::testing::TempDir("7s");
  testing::WriteSevenScenesDataset(scenes, 2);
  const auto seq = OpenSequence(scenes);
  EXPECT_EQ(seq->Format(), "7scenes");
  EXPECT_EQ(seq->NumFrames(), 2u);
}

TEST(Sequence, OpenSequenceErrorsSayWhatWasLookedFor) {
  const std::string missing = IoErrorOf([] { OpenSequence("/nonexistent/dataset"); });
  EXPECT_NE(missing.find("/nonexistent/dataset: dataset path does not exist"), std::string::npos);
  const fs::path empty = hsdslam::testing::TempDir("empty");
  const std::string unknown = IoErrorOf([&] { OpenSequence(empty); });
  EXPECT_NE(unknown.find(empty.string()), std::string::npos);
  for (const char* what : {"KITTI odometry", "KITTI raw", "TUM RGB-D", "7-Scenes"}) {
    EXPECT_NE(unknown.find(what), std::string::npos) << unknown;
  }
  testing::WriteText(empty / "file.txt", "x");
  EXPECT_NE(IoErrorOf([&] { OpenSequence(empty / "file.txt"); }).find("not a folder"),
            std::string::npos);
}

TEST(Sequence, OpenSequenceOnRealData) {
  const fs::path data = hsdslam::testing::SharedData("");
  HSDSLAM_REQUIRE_DATA(data / "tum-rgbd");
  HSDSLAM_REQUIRE_DATA(data / "7scenes");
  HSDSLAM_REQUIRE_DATA(data / "kitti-odometry");
  HSDSLAM_REQUIRE_DATA(data / "kitti-raw");
  EXPECT_EQ(OpenSequence(data / "tum-rgbd/rgbd_dataset_freiburg1_xyz_first37")->Format(),
            "tum-rgbd");
  EXPECT_EQ(OpenSequence(data / "7scenes")->NumFrames(), 600u);
  const auto kitti = OpenSequence(data / "kitti-odometry/sequences/06");
  EXPECT_EQ(kitti->Format(), "kitti-odometry");
  EXPECT_EQ(kitti->NumFrames(), 51u);
  // The root holds two sequences: ambiguous, and the error names them.
  const std::string two = IoErrorOf([&] { OpenSequence(data / "kitti-odometry"); });
  EXPECT_NE(two.find("00 06"), std::string::npos) << two;
  const auto raw = OpenSequence(data / "kitti-raw/2011_09_26/2011_09_26_drive_0001_sync");
  EXPECT_EQ(raw->Format(), "kitti-raw");
  EXPECT_EQ(raw->NumFrames(), 10u);
}

TEST(Sequence, OpenSequenceUsesTheOnlySequenceOfARoot) {
  const fs::path data = hsdslam::testing::SharedData("kitti-odometry");
  HSDSLAM_REQUIRE_DATA(data);
  // A root whose sequences/ holds one sequence (a link to the real one) opens that sequence.
  const fs::path root = hsdslam::testing::TempDir("root");
  fs::create_directories(root / "sequences");
  fs::create_directory_symlink(fs::absolute(data / "sequences/06"), root / "sequences/06");
  const auto seq = OpenSequence(root);
  EXPECT_EQ(seq->Format(), "kitti-odometry");
  EXPECT_EQ(seq->NumFrames(), 51u);
}

}  // namespace
}  // namespace hsdslam::io
