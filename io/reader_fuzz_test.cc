// Random and truncated input to every reader: each load either succeeds or throws IoError. Any
// other exception fails the test, and a crash (or a sanitizer report under ASan/UBSan) fails CI.
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "io/depth_image.h"
#include "io/error.h"
#include "io/kitti_odometry.h"
#include "io/kitti_raw.h"
#include "io/lidar.h"
#include "io/ply.h"
#include "io/seven_scenes.h"
#include "io/testing_datasets.h"
#include "io/trajectory.h"
#include "io/tum_rgbd.h"
#include "tests/testing.h"

namespace hsdslam::io {
namespace {

namespace fs = std::filesystem;
using testing::ReadText;
using testing::WriteText;

// Text that readers find hard: non-numbers, non-finite and overflowing values, odd separators.
const std::vector<std::string> kGarbageTokens = {
    "nan", "-inf", "inf", "1e400", "-1e-400", "abc", "0", "-1", "#", "P0:", "\t", "", "1.2.3",
    "99999999999999999999999", "0x1p3", "+", "-", "end_header", "element vertex 5", "property",
    "rgb/1.png", "P_rect_02:", "S_rect_02: 1 1", "2011-09-26 13:02:25.9", "\r"};

std::string RandomLine(std::mt19937& rng) {
  std::uniform_int_distribution<int> count(0, 14);
  std::uniform_int_distribution<size_t> pick(0, kGarbageTokens.size() - 1);
  std::uniform_int_distribution<int> byte(0, 255);
  std::string line;
  const int n = count(rng);
  for (int i = 0; i < n; ++i) {
    if (rng() % 5 == 0) {
      line += static_cast<char>(byte(rng));  // raw bytes, NUL included
    } else {
      line += kGarbageTokens[pick(rng)];
    }
    line += ' ';
  }
  return line;
}

// One of: truncate at a random offset, overwrite random bytes, insert a garbage line, delete or
// duplicate a line.
std::string Mutate(const std::string& original, std::mt19937& rng) {
  std::string s = original;
  const size_t size = std::max<size_t>(s.size(), 1);
  std::uniform_int_distribution<size_t> offset(0, size - 1);
  switch (rng() % 5) {
    case 0:
      s.resize(std::min(s.size(), offset(rng)));
      break;
    case 1: {
      if (s.empty()) break;
      const int flips = 1 + static_cast<int>(rng() % 4);
      for (int i = 0; i < flips; ++i) s[offset(rng) % s.size()] = static_cast<char>(rng() % 256);
      break;
    }
    case 2: {
      size_t at = s.find('\n', offset(rng));
      at = at == std::string::npos ? s.size() : at + 1;
      s.insert(at, RandomLine(rng) + "\n");
      break;
    }
    case 3: {
      const size_t begin = s.rfind('\n', offset(rng));
      const size_t from = begin == std::string::npos ? 0 : begin + 1;
      const size_t end = s.find('\n', from);
      s.erase(from, end == std::string::npos ? std::string::npos : end - from + 1);
      break;
    }
    default: {
      const size_t begin = s.rfind('\n', offset(rng));
      const size_t from = begin == std::string::npos ? 0 : begin + 1;
      const size_t end = s.find('\n', from);
      s.insert(from, s.substr(from, end == std::string::npos ? std::string::npos : end - from + 1));
      break;
    }
  }
  return s;
}

struct Tally {
  int ok = 0;
  int io_errors = 0;
};

// Runs `load` after writing a mutation of `file`, then restores the file.
template <typename Fn>
void FuzzFile(const fs::path& file, int cases, std::mt19937& rng, Tally* tally, Fn&& load) {
  const std::string original = ReadText(file);
  for (int c = 0; c < cases; ++c) {
    WriteText(file, Mutate(original, rng));
    try {
      load();
      ++tally->ok;
    } catch (const IoError&) {
      ++tally->io_errors;
    } catch (const std::exception& e) {
      ADD_FAILURE() << file << " (case " << c << "): not an IoError: " << e.what();
    }
  }
  WriteText(file, original);
}

// Both outcomes must occur, or the mutations (or the readers) are not being exercised.
void ExpectBothOutcomes(const Tally& t, const std::string& what) {
  EXPECT_GT(t.ok, 0) << what << ": no mutated input was accepted";
  EXPECT_GT(t.io_errors, 0) << what << ": no mutated input was rejected";
}

TEST(ReaderFuzz, TumRgbd) {
  const fs::path dir = hsdslam::testing::TempDir("rgbd_dataset_freiburg1_fuzz");
  testing::WriteTumDataset(dir, 2);
  std::mt19937 rng(1);
  Tally t;
  auto load = [&] {
    const auto seq = OpenTumRgbd(dir);
    for (size_t i = 0; i < seq->NumFrames(); ++i) {
      seq->GroundTruth(i);
      seq->LoadFrame(i);
    }
  };
  for (const char* list : {"rgb.txt", "depth.txt", "groundtruth.txt"}) {
    FuzzFile(dir / list, 20, rng, &t, load);
  }
  for (const auto& sub : {"rgb", "depth"}) {
    for (const auto& e : fs::directory_iterator(dir / sub)) {
      FuzzFile(e.path(), 4, rng, &t, load);
      break;
    }
  }
  ExpectBothOutcomes(t, "TUM RGB-D");
}

TEST(ReaderFuzz, SevenScenes) {
  const fs::path dir = hsdslam::testing::TempDir("7scenes");
  testing::WriteSevenScenesDataset(dir, 2);
  std::mt19937 rng(2);
  Tally t;
  auto load = [&] {
    const auto seq = OpenSevenScenes(dir);
    for (size_t i = 0; i < seq->NumFrames(); ++i) seq->LoadFrame(i);
  };
  FuzzFile(dir / "frame-000001.pose.txt", 30, rng, &t, load);
  FuzzFile(dir / "camera-intrinsics.txt", 25, rng, &t, load);
  FuzzFile(dir / "frame-000000.depth.png", 6, rng, &t, load);
  FuzzFile(dir / "frame-000000.color.jpg", 6, rng, &t, load);
  ExpectBothOutcomes(t, "7-Scenes");
}

TEST(ReaderFuzz, Ply) {
  const fs::path dir = hsdslam::testing::TempDir("ply");
  PointCloud cloud;
  for (int i = 0; i < 6; ++i) {
    cloud.points.emplace_back(i, 2.0f * i, -1.0f);
    cloud.normals.emplace_back(0, 0, 1);
    cloud.colors.push_back({1, 2, static_cast<uint8_t>(i)});
    cloud.extra["w"].push_back(0.5f * i);
  }
  WritePly(dir / "binary.ply", cloud);
  WriteText(dir / "ascii.ply",
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            "property double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\n"
            "property int id\nelement face 1\nproperty list uchar int vertex_indices\n"
            "end_header\n0 0 0 1 2 3 4\n1 0 0 5 6 7 8\n0 1 0.5 9 10 11 12\n3 0 1 2\n");
  std::mt19937 rng(3);
  Tally t;
  for (const char* name : {"binary.ply", "ascii.ply"}) {
    FuzzFile(dir / name, 60, rng, &t, [&] { ReadPly(dir / name); });
  }
  ExpectBothOutcomes(t, "PLY");
}

TEST(ReaderFuzz, Trajectories) {
  const fs::path dir = hsdslam::testing::TempDir("traj");
  Trajectory traj;
  for (int i = 0; i < 5; ++i) {
    traj.stamps.push_back(0.1 * i);
    traj.poses.push_back(geometry::SE3::Exp((geometry::Vec6() << i, 0, 1, 0.1 * i, 0, 0.2)
                                                .finished()));
  }
  WriteKittiTrajectory(dir / "kitti.txt", traj);
  WriteTumTrajectory(dir / "tum.txt", traj);
  std::mt19937 rng(4);
  Tally t;
  FuzzFile(dir / "kitti.txt", 30, rng, &t, [&] { ReadKittiTrajectory(dir / "kitti.txt"); });
  FuzzFile(dir / "tum.txt", 30, rng, &t, [&] { ReadTumTrajectory(dir / "tum.txt"); });
  for (const char* name : {"kitti.txt", "tum.txt"}) {
    FuzzFile(dir / name, 15, rng, &t, [&] { ReadTrajectory(dir / name); });
  }
  ExpectBothOutcomes(t, "trajectories");
}

TEST(ReaderFuzz, DepthPng) {
  const fs::path file = hsdslam::testing::TempDir("depth") / "d.png";
  cv::Mat raw(24, 32, CV_16UC1);
  for (int r = 0; r < raw.rows; ++r) {
    for (int c = 0; c < raw.cols; ++c) raw.at<uint16_t>(r, c) = static_cast<uint16_t>(r * 999 + c);
  }
  cv::imwrite(file.string(), raw);
  std::mt19937 rng(5);
  Tally t;
  FuzzFile(file, 40, rng, &t, [&] { ReadDepthPng(file, 256.0, uint16_t{65535}); });
  // Truncation and byte flips of a PNG are almost always caught by its CRCs; accepted inputs come
  // from the cases that only touch bytes past the end chunk.
  EXPECT_GT(t.io_errors, 0);
}

TEST(ReaderFuzz, KittiOdometry) {
  const fs::path root = hsdslam::testing::TempDir("kitti");
  const fs::path seq_dir = root / "sequences" / "00";
  fs::create_directories(seq_dir / "image_0");
  fs::create_directories(root / "poses");
  std::string times, poses;
  for (int i = 0; i < 3; ++i) {
    char name[16];
    std::snprintf(name, sizeof(name), "%06d.png", i);
    cv::imwrite((seq_dir / "image_0" / name).string(), cv::Mat(32, 64, CV_8UC1, cv::Scalar(i)));
    times += testing::Stamp(0.1 * i) + "\n";
    poses += "1 0 0 0 0 1 0 0 0 0 1 " + std::to_string(i) + "\n";
  }
  WriteText(seq_dir / "calib.txt",
            "P0: 50 0 32 0 0 50 16 0 0 0 1 0\nP1: 50 0 32 -27 0 50 16 0 0 0 1 0\n"
            "P2: 50 0 32 2 0 50 16 0 0 0 1 0\nP3: 50 0 32 -25 0 50 16 0 0 0 1 0\n");
  WriteText(seq_dir / "times.txt", times);
  WriteText(root / "poses" / "00.txt", poses);
  // The clean sequence opens, so failures below come from the mutations.
  ASSERT_EQ(OpenKittiOdometry(seq_dir)->NumFrames(), 3u);

  std::mt19937 rng(6);
  Tally t;
  auto load = [&] {
    const auto seq = OpenKittiOdometry(seq_dir);
    for (size_t i = 0; i < seq->NumFrames(); ++i) {
      seq->GroundTruth(i);
      seq->LoadFrame(i);
    }
  };
  FuzzFile(seq_dir / "calib.txt", 30, rng, &t, load);
  FuzzFile(seq_dir / "times.txt", 25, rng, &t, load);
  FuzzFile(root / "poses" / "00.txt", 25, rng, &t, load);
  FuzzFile(seq_dir / "image_0" / "000001.png", 5, rng, &t, load);
  ExpectBothOutcomes(t, "KITTI odometry");

  LidarScan scan;
  for (int i = 0; i < 20; ++i) scan.points.emplace_back(i, -i, 0.5f * i, 0.25f);
  WriteKittiVelodyneBin(root / "scan.bin", scan);
  Tally tv;
  FuzzFile(root / "scan.bin", 30, rng, &tv, [&] { ReadKittiVelodyneBin(root / "scan.bin"); });
  ExpectBothOutcomes(tv, "velodyne .bin");
}

TEST(ReaderFuzz, KittiRaw) {
  const fs::path real = hsdslam::testing::SharedData("kitti-raw/2011_09_26");
  HSDSLAM_REQUIRE_DATA(real);
  // A two-frame drive: the real calibration and OXTS text, synthetic images and scans.
  const fs::path date = hsdslam::testing::TempDir("raw") / "2011_09_26";
  const fs::path drive = date / "2011_09_26_drive_0001_sync";
  const fs::path real_drive = real / "2011_09_26_drive_0001_sync";
  for (const char* f : {"calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"}) {
    fs::create_directories(date);
    fs::copy_file(real / f, date / f);
  }
  fs::create_directories(drive / "image_02" / "data");
  fs::create_directories(drive / "velodyne_points" / "data");
  fs::create_directories(drive / "oxts" / "data");
  fs::copy_file(real_drive / "image_02" / "timestamps.txt", drive / "image_02" / "timestamps.txt");
  LidarScan scan;
  for (int i = 0; i < 20; ++i) scan.points.emplace_back(5.0f + i, 0.1f * i, -1.0f, 0.5f);
  for (const char* stem : {"0000000000", "0000000001"}) {
    cv::imwrite((drive / "image_02" / "data" / (std::string(stem) + ".png")).string(),
                cv::Mat(375, 1242, CV_8UC3, cv::Scalar(10, 20, 30)));
    WriteKittiVelodyneBin(drive / "velodyne_points" / "data" / (std::string(stem) + ".bin"), scan);
    fs::copy_file(real_drive / "oxts" / "data" / (std::string(stem) + ".txt"),
                  drive / "oxts" / "data" / (std::string(stem) + ".txt"));
  }
  ASSERT_EQ(OpenKittiRaw(drive)->NumFrames(), 2u);

  std::mt19937 rng(7);
  Tally t;
  auto load = [&] {
    const auto seq = OpenKittiRaw(drive);
    for (size_t i = 0; i < seq->NumFrames(); ++i) {
      seq->GroundTruth(i);
      seq->LoadLidar(i);
    }
    seq->LoadFrame(0);
  };
  FuzzFile(date / "calib_cam_to_cam.txt", 20, rng, &t, load);
  FuzzFile(date / "calib_velo_to_cam.txt", 12, rng, &t, load);
  FuzzFile(date / "calib_imu_to_velo.txt", 10, rng, &t, load);
  FuzzFile(drive / "image_02" / "timestamps.txt", 10, rng, &t, load);
  FuzzFile(drive / "oxts" / "data" / "0000000001.txt", 12, rng, &t, load);
  FuzzFile(drive / "velodyne_points" / "data" / "0000000000.bin", 8, rng, &t, load);
  ExpectBothOutcomes(t, "KITTI raw");
}

}  // namespace
}  // namespace hsdslam::io
