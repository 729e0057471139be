#include "sparse/map_io.h"

#include <gtest/gtest.h>
#include <unistd.h>

#include <fstream>
#include <random>

#include "io/binary_archive.h"
#include "io/error.h"
#include "io/sequence.h"
#include "sparse/sparse_slam.h"
#include "tests/testing.h"

namespace hsdslam::sparse {
namespace {

namespace fs = std::filesystem;
const char* kTum = "tum-rgbd/rgbd_dataset_freiburg1_xyz_first37";

std::vector<uint8_t> ReadBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void WriteBytes(const fs::path& p, const std::vector<uint8_t>& b) {
  std::ofstream(p, std::ios::binary)
      .write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// A map of the first frames of fr1/xyz, saved once for all tests of this file.
class SparseMapIo : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    const fs::path path = testing::SharedData(kTum);
    if (!fs::exists(path)) return;
    seq_ = io::OpenSequence(path);
    std::vector<cv::Mat> grays;
    for (size_t i = 0; i < 10; ++i) grays.push_back(seq_->LoadFrame(i).gray);
    vocab_ = std::make_shared<Vocabulary>(
        TrainFromImages(grays, OrbExtractor(SparseSlamOptions{}.orb), VocabularyOptions{}));
    // One folder per process: CTest runs the tests of this file as parallel processes.
    dir_ =
        fs::temp_directory_path() / "hsdslam_tests" / ("SparseMapIo_" + std::to_string(::getpid()));
    fs::create_directories(dir_);
    SparseSlam slam(seq_->Camera(), seq_->Baseline(), vocab_, SparseSlamOptions{});
    for (size_t i = 0; i < kMapFrames; ++i) {
      const io::Frame f = seq_->LoadFrame(i);
      slam.ProcessFrame(f.gray, f.depth, i, f.timestamp);
    }
    slam.Finish();
    mapped_ = slam.Trajectory();
    slam.SaveMap(dir_ / "sparse.map");
  }
  static void TearDownTestSuite() {
    seq_.reset();
    vocab_.reset();
    fs::remove_all(dir_);
  }
  void SetUp() override {
    if (!seq_) GTEST_SKIP() << "real data not found at " << testing::SharedData(kTum);
  }
  std::unique_ptr<SparseSlam> NewSlam() const {
    return std::make_unique<SparseSlam>(seq_->Camera(), seq_->Baseline(), vocab_,
                                        SparseSlamOptions{});
  }

  static constexpr size_t kMapFrames = 30;
  static inline std::unique_ptr<io::Sequence> seq_;
  static inline std::shared_ptr<const Vocabulary> vocab_;
  static inline fs::path dir_;
  static inline std::vector<TrajectoryEntry> mapped_;
};

TEST_F(SparseMapIo, LoadThenSaveIsByteIdentical) {
  auto slam = NewSlam();
  slam->LoadMap(dir_ / "sparse.map", false);
  EXPECT_GT(slam->NumKeyFrames(), 1u);
  EXPECT_GT(slam->NumMapPoints(), 100u);
  slam->SaveMap(dir_ / "again.map");
  EXPECT_EQ(ReadBytes(dir_ / "sparse.map"), ReadBytes(dir_ / "again.map"));
}

// A second run that starts in the middle of the mapped frames relocalises on its first frame and
// reports poses in the map's frame (they agree with the first run's poses of the same frames).
TEST_F(SparseMapIo, LocalizationRelocalisesIntoTheLoadedMapAndLeavesItUnchanged) {
  auto slam = NewSlam();
  slam->LoadMap(dir_ / "sparse.map", true);
  const size_t keyframes = slam->NumKeyFrames();
  std::vector<FrameResult> results;
  for (size_t i = 15; i < 37; ++i) {
    const io::Frame f = seq_->LoadFrame(i);
    results.push_back(slam->ProcessFrame(f.gray, f.depth, i, f.timestamp));
  }
  slam->Finish();
  ASSERT_EQ(results.front().state, TrackingState::kOk);
  EXPECT_EQ(results.front().method, TrackingMethod::kRelocalisation);
  for (const auto& r : results) EXPECT_EQ(r.state, TrackingState::kOk) << r.index;
  EXPECT_EQ(slam->NumKeyFrames(), keyframes);
  for (const FrameResult& r : results) {
    if (r.index >= kMapFrames) break;
    const TrajectoryEntry& m = mapped_[r.index];
    ASSERT_EQ(m.index, r.index);
    EXPECT_LT((m.T_world_cam.Translation() - r.T_world_cam->Translation()).norm(), 0.02) << r.index;
  }
}

TEST_F(SparseMapIo, ExtendingTheLoadedMapAddsKeyFrames) {
  auto slam = NewSlam();
  slam->LoadMap(dir_ / "sparse.map", false);
  const size_t keyframes = slam->NumKeyFrames();
  for (size_t i = 20; i < 37; ++i) {
    const io::Frame f = seq_->LoadFrame(i);
    EXPECT_EQ(slam->ProcessFrame(f.gray, f.depth, i, f.timestamp).state, TrackingState::kOk) << i;
  }
  slam->Finish();
  EXPECT_GT(slam->NumKeyFrames(), keyframes);
}

TEST_F(SparseMapIo, OtherVocabularyOrCameraIsRefusedWithTheFileName) {
  std::vector<cv::Mat> grays{seq_->LoadFrame(20).gray, seq_->LoadFrame(30).gray};
  auto other = std::make_shared<Vocabulary>(
      TrainFromImages(grays, OrbExtractor(SparseSlamOptions{}.orb), VocabularyOptions{}));
  SparseSlam slam(seq_->Camera(), seq_->Baseline(), other, SparseSlamOptions{});
  try {
    slam.LoadMap(dir_ / "sparse.map", false);
    ADD_FAILURE() << "loaded with another vocabulary";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("sparse.map"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("vocabulary"), std::string::npos) << e.what();
  }
  EXPECT_EQ(slam.NumKeyFrames(), 0u);
  SparseSlam half(seq_->Camera().Scaled(0.5, 0.5), seq_->Baseline(), vocab_, SparseSlamOptions{});
  EXPECT_THROW(half.LoadMap(dir_ / "sparse.map", false), io::IoError);
}

TEST_F(SparseMapIo, FuzzedFilesAreRefusedCleanly) {
  const std::vector<uint8_t> good = ReadBytes(dir_ / "sparse.map");
  const fs::path bad = dir_ / "bad.map";
  std::mt19937 rng(3);
  for (int i = 0; i < 60; ++i) {
    std::vector<uint8_t> b = good;
    if (i % 2 == 0) {
      b.resize(rng() % b.size());
    } else {
      b[rng() % b.size()] ^= static_cast<uint8_t>(1 + rng() % 255);
    }
    WriteBytes(bad, b);
    auto slam = NewSlam();
    EXPECT_THROW(slam->LoadMap(bad, false), io::IoError) << i;
    EXPECT_EQ(slam->NumKeyFrames(), 0u);
  }
}

// Past the checksum: the decoder alone refuses or accepts corrupt payloads, never reads out of
// bounds or allocates what the bytes cannot hold.
TEST_F(SparseMapIo, FuzzedPayloadsDecodeCleanlyOrFail) {
  auto owner = NewSlam();
  owner->LoadMap(dir_ / "sparse.map", false);
  const std::vector<uint8_t> good = EncodeSparseMap(owner->map(), owner->calibration(), *vocab_);
  // Non-owning: `owner` outlives every decoded map.
  const std::shared_ptr<const Calibration> calib(std::shared_ptr<void>(), &owner->calibration());
  std::mt19937 rng(5);
  int accepted = 0;
  for (int i = 0; i < 300; ++i) {
    std::vector<uint8_t> b = good;
    const int flips = 1 + static_cast<int>(rng() % 3);
    for (int f = 0; f < flips; ++f) {
      b[16 + rng() % (b.size() - 16)] ^= static_cast<uint8_t>(1 + rng() % 255);
    }
    if (i % 4 == 0) b.resize(rng() % b.size());
    Map map;
    KeyFrameDatabase db;
    try {
      DecodeSparseMap(b, "payload", calib, *vocab_, &map, &db);
      ++accepted;
      EXPECT_EQ(db.Size(), map.NumKeyFrames());
    } catch (const io::IoError&) {
      EXPECT_EQ(map.NumKeyFrames(), 0u);
    }
  }
  EXPECT_LT(accepted, 300);
}

}  // namespace
}  // namespace hsdslam::sparse
