#include "io/kitti_odometry.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <random>
#include <sstream>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "io/depth_image.h"
#include "io/error.h"
#include "io/lidar.h"
#include "tests/testing.h"

namespace hsdslam::io {
namespace {

namespace fs = std::filesystem;
using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

// Small synthetic sequences: K = [100 0 20; 0 100 15; 0 0 1], 40x30 images.
constexpr double kF = 100.0, kCx = 20.0, kCy = 15.0;
constexpr int kW = 40, kH = 30;
const Vec3 kT1(-0.5, 0.0, 0.0);       // cam0 -> cam1 offset
const Vec3 kT2(0.06, -0.001, 0.004);  // cam0 -> cam2
const Vec3 kT3(-0.47, 0.002, 0.005);  // cam0 -> cam3

struct Spec {
  bool gray = true, gray_right = false, color = false, color_right = false;
  int frames = 3;
  bool labelled = true;
  int p_rows = 4;
  bool tr = false;
  bool times = true;
  double dt = 0.1;
  bool poses = true;
  bool poses_final_newline = true;
  bool depth = false, velodyne = false;
};

std::string Row(const Vec3& t) {
  const Eigen::Vector3d p = (Eigen::Matrix3d() << kF, 0, kCx, 0, kF, kCy, 0, 0, 1).finished() * t;
  std::ostringstream s;
  s << std::setprecision(12) << kF << " 0 " << kCx << " " << p.x() << " 0 " << kF << " " << kCy
    << " " << p.y() << " 0 0 1 " << p.z();
  return s.str();
}

geometry::Mat3 TrRotation() {
  geometry::Mat3 R;
  R << 0, -1, 0, 0, 0, -1, 1, 0, 0;
  return R;
}
const Vec3 kTrT(0.01, -0.08, -0.27);

SE3 PoseOf(int k) { return SE3(SO3::Exp(Vec3(0, 0.1 * k, 0)), Vec3(0.2 * k, 0, 1.0 * k)); }

void WriteText(const fs::path& file, const std::string& text) {
  fs::create_directories(file.parent_path());
  std::ofstream(file) << text;
}

std::string Name(int k) {
  std::ostringstream s;
  s << std::setw(6) << std::setfill('0') << k;
  return s.str();
}

fs::path WriteSequence(const fs::path& root, const std::string& seq, const Spec& spec) {
  const fs::path dir = root / "sequences" / seq;
  std::ostringstream calib;
  const Vec3 rows[4] = {Vec3::Zero(), kT1, kT2, kT3};
  for (int r = 0; r < spec.p_rows; ++r) {
    if (spec.labelled) calib << "P" << r << ": ";
    calib << Row(rows[r]) << "\n";
  }
  if (spec.tr) {
    if (spec.labelled) calib << "Tr: ";
    const geometry::Mat3 R = TrRotation();
    for (int r = 0; r < 3; ++r) {
      calib << R(r, 0) << " " << R(r, 1) << " " << R(r, 2) << " " << kTrT[r]
            << (r < 2 ? " " : "\n");
    }
  }
  WriteText(dir / "calib.txt", calib.str());
  const cv::Mat gray(kH, kW, CV_8UC1, cv::Scalar(90));
  const cv::Mat color(kH, kW, CV_8UC3, cv::Scalar(10, 120, 200));
  std::ostringstream times, poses;
  for (int k = 0; k < spec.frames; ++k) {
    const std::string png = Name(k) + ".png";
    const std::pair<bool, std::string> folders[4] = {{spec.gray, "image_0"},
                                                     {spec.gray_right, "image_1"},
                                                     {spec.color, "image_2"},
                                                     {spec.color_right, "image_3"}};
    for (const auto& [on, folder] : folders) {
      if (!on) continue;
      fs::create_directories(dir / folder);
      const bool is_color = folder == "image_2" || folder == "image_3";
      cv::imwrite((dir / folder / png).string(), is_color ? color : gray);
    }
    if (spec.depth) {
      WriteDepthPng(dir / "depth" / png, cv::Mat(kH, kW, CV_32FC1, cv::Scalar(2.5f + k)));
    }
    if (spec.velodyne) {
      LidarScan scan;
      scan.points.emplace_back(5.0f, 0.0f, 0.0f, 1.0f);
      WriteKittiVelodyneBin(dir / "velodyne" / (Name(k) + ".bin"), scan);
    }
    times << std::setprecision(12) << spec.dt * k << "\n";
    const geometry::Mat34 M = PoseOf(k).Matrix34();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 4; ++c) poses << std::setprecision(15) << M(r, c) << ' ';
    }
    if (k + 1 < spec.frames || spec.poses_final_newline) poses << '\n';
  }
  if (spec.times) WriteText(dir / "times.txt", times.str());
  if (spec.poses) WriteText(root / "poses" / (seq + ".txt"), poses.str());
  return dir;
}

// Runs `fn`, expects an IoError whose message holds every one of `parts`.
template <typename Fn>
void ExpectIoError(Fn fn, std::initializer_list<std::string> parts) {
  try {
    fn();
    ADD_FAILURE() << "expected IoError";
  } catch (const IoError& e) {
    for (const std::string& p : parts) {
      EXPECT_NE(std::string(e.what()).find(p), std::string::npos)
          << "'" << e.what() << "' lacks '" << p << "'";
    }
  }
}

bool HasChannel(const Sequence& s, Channel c) {
  const auto ch = s.Channels();
  return std::find(ch.begin(), ch.end(), c) != ch.end();
}

bool HasNote(const Sequence& s, const std::string& text) {
  for (const auto& n : s.Notes()) {
    if (n.find(text) != std::string::npos) return true;
  }
  return false;
}

double PathLength(const Sequence& s) {
  double len = 0;
  for (size_t i = 1; i < s.NumFrames(); ++i) {
    len += (s.GroundTruth(i)->Translation() - s.GroundTruth(i - 1)->Translation()).norm();
  }
  return len;
}

TEST(KittiOdometry, GreyOnlyLabelledFourRows) {
  const auto root = testing::TempDir("kitti");
  const fs::path dir = WriteSequence(root, "00", Spec{});
  EXPECT_TRUE(LooksLikeKittiOdometrySequence(dir));
  const auto seq = OpenKittiOdometry(dir);
  EXPECT_EQ(seq->Format(), "kitti-odometry");
  ASSERT_EQ(seq->NumFrames(), 3u);
  EXPECT_EQ(seq->FrameName(2), "000002");
  const auto cam = seq->Camera();
  EXPECT_EQ(cam.width(), kW);
  EXPECT_EQ(cam.height(), kH);
  EXPECT_DOUBLE_EQ(cam.fx(), kF);
  EXPECT_DOUBLE_EQ(cam.cy(), kCy);
  EXPECT_DOUBLE_EQ(seq->Baseline(), 0.0);  // no image_1
  EXPECT_NEAR(seq->RateHz(), 10.0, 1e-9);
  EXPECT_NEAR(seq->Timestamp(2), 0.2, 1e-12);
  EXPECT_EQ(seq->CameraHeight().value_or(0), 1.65);
  EXPECT_FALSE(HasChannel(*seq, Channel::kColor));
  EXPECT_TRUE(HasChannel(*seq, Channel::kGroundTruth));
  // Grey camera = cam0: the ground truth is the file's, unchanged.
  EXPECT_TRUE(seq->GroundTruth(2)->Matrix().isApprox(PoseOf(2).Matrix(), 1e-9));
  const Frame f = seq->LoadFrame(1);
  EXPECT_EQ(f.gray.type(), CV_8UC1);
  EXPECT_TRUE(f.color.empty());
  EXPECT_TRUE(f.right.empty());
  EXPECT_TRUE(f.depth.empty());
  ASSERT_TRUE(f.T_world_cam.has_value());
  EXPECT_EQ(f.name, "000001");
  EXPECT_THROW(seq->LoadFrame(3), std::out_of_range);
}

TEST(KittiOdometry, UnlabelledTwoRowsGreyStereoNoTimes) {
  const auto root = testing::TempDir("kitti");
  Spec spec;
  spec.labelled = false;
  spec.p_rows = 2;
  spec.gray_right = true;
  spec.times = false;
  spec.poses_final_newline = false;
  const auto seq = OpenKittiOdometry(WriteSequence(root, "06", spec));
  EXPECT_NEAR(seq->Baseline(), 0.5, 1e-12);
  EXPECT_TRUE(HasChannel(*seq, Channel::kRight));
  EXPECT_EQ(seq->RateHz(), 10.0);
  EXPECT_TRUE(HasNote(*seq, "10 Hz assumed")) << "notes lack the 10 Hz remark";
  EXPECT_NEAR(seq->Timestamp(2), 0.2, 1e-12);
  EXPECT_EQ(seq->LoadFrame(0).right.type(), CV_8UC1);
  EXPECT_TRUE(seq->GroundTruth(2).has_value());
}

TEST(KittiOdometry, RateFromTimes) {
  const auto root = testing::TempDir("kitti");
  Spec spec;
  spec.dt = 0.05;
  spec.frames = 4;
  const auto seq = OpenKittiOdometry(WriteSequence(root, "00", spec));
  EXPECT_NEAR(seq->RateHz(), 20.0, 1e-6);
  EXPECT_FALSE(HasNote(*seq, "10 Hz"));
}

TEST(KittiOdometry, ColourCameraChannelsAndOffsets) {
  const auto root = testing::TempDir("kitti");
  Spec spec;
  spec.color = true;
  spec.color_right = true;
  spec.gray_right = true;
  spec.tr = true;
  spec.depth = true;
  spec.velodyne = true;
  const auto seq = OpenKittiOdometry(WriteSequence(root, "03", spec));
  for (Channel c : {Channel::kColor, Channel::kRight, Channel::kDepth, Channel::kGroundTruthDepth,
                    Channel::kLidar, Channel::kGroundTruth}) {
    EXPECT_TRUE(HasChannel(*seq, c)) << ChannelName(c);
  }
  // Colour stereo: the baseline is between cam2 and cam3.
  EXPECT_NEAR(seq->Baseline(), kT2.x() - kT3.x(), 1e-9);
  // Ground truth moved from cam0 to cam2: T_world_cam2 = T_world_cam0 * T_cam0_cam2.
  const SE3 T_cam0_cam2(SO3(), -kT2);
  for (size_t i = 0; i < seq->NumFrames(); ++i) {
    EXPECT_TRUE(seq->GroundTruth(i)->Matrix().isApprox(
        (PoseOf(static_cast<int>(i)) * T_cam0_cam2).Matrix(), 1e-9));
  }
  // cam2's centre sits at -t2 in cam0's frame.
  EXPECT_TRUE(seq->GroundTruth(0)->Translation().isApprox(-kT2, 1e-9));
  // LiDAR extrinsics: Tr (velodyne -> cam0) then cam0 -> cam2.
  const SE3 expected = SE3(SO3(), kT2) * SE3(SO3(TrRotation()), kTrT);
  ASSERT_TRUE(seq->T_cam_lidar().has_value());
  EXPECT_TRUE(seq->T_cam_lidar()->Matrix().isApprox(expected.Matrix(), 1e-9));
  const auto scan = seq->LoadLidar(1);
  ASSERT_TRUE(scan.has_value());
  EXPECT_EQ(scan->points.size(), 1u);

  const Frame f = seq->LoadFrame(2);
  EXPECT_EQ(f.color.type(), CV_8UC3);
  EXPECT_EQ(f.gray.type(), CV_8UC1);
  EXPECT_EQ(f.right.type(), CV_8UC3);
  ASSERT_EQ(f.depth.type(), CV_32FC1);
  EXPECT_NEAR(f.depth.at<float>(3, 4), 4.5f, 1.0 / 256);
  const auto gt_depth = seq->LoadGroundTruthDepth(2);
  ASSERT_TRUE(gt_depth.has_value());
  EXPECT_EQ(cv::countNonZero(*gt_depth != f.depth), 0);
}

TEST(KittiOdometry, DatasetRootWithOneSequenceOpensIt) {
  const auto root = testing::TempDir("kitti");
  WriteSequence(root, "05", Spec{});
  const auto seq = OpenKittiOdometry(root);
  EXPECT_EQ(seq->Root().filename(), "05");
  EXPECT_EQ(seq->NumFrames(), 3u);
  // A trailing slash on the sequence folder must still find ../../poses/05.txt.
  const auto seq2 = OpenKittiOdometry(root.string() + "/sequences/05/");
  EXPECT_TRUE(seq2->GroundTruth(0).has_value());
}

TEST(KittiOdometry, DatasetRootWithTwoSequencesNamesThem) {
  const auto root = testing::TempDir("kitti");
  WriteSequence(root, "01", Spec{});
  WriteSequence(root, "02", Spec{});
  ExpectIoError([&] { OpenKittiOdometry(root); }, {"sequences", "01", "02"});
}

TEST(KittiOdometry, MissingFolderAndMissingCalib) {
  const auto root = testing::TempDir("kitti");
  ExpectIoError([&] { OpenKittiOdometry(root / "nope"); }, {"nope", "does not exist"});
  ExpectIoError([&] { OpenKittiOdometry(root); }, {root.filename().string()});
  const fs::path dir = WriteSequence(root, "00", Spec{});
  fs::remove(dir / "calib.txt");
  EXPECT_FALSE(LooksLikeKittiOdometrySequence(dir));
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"calib.txt", "missing"});
  fs::remove_all(dir / "image_0");
  WriteText(dir / "calib.txt", "P0: " + Row(Vec3::Zero()) + "\n");
  fs::create_directories(dir / "image_0");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"image_0", "no .png"});
}

TEST(KittiOdometry, MalformedAndShortCalibLines) {
  const auto root = testing::TempDir("kitti");
  const fs::path dir = WriteSequence(root, "00", Spec{});
  WriteText(dir / "calib.txt", "P0: " + Row(Vec3::Zero()) + "\nP1: 1 2 x 4 5 6 7 8 9 10 11 12\n");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"calib.txt:2", "not a number"});
  WriteText(dir / "calib.txt", "P0: 100 0 20 0 0 100 15 0 0 0 1\n");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"calib.txt:1", "expected 12"});
  WriteText(dir / "calib.txt", "P0: " + Row(Vec3::Zero()) + "\n" + Row(kT1) + "\n");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"calib.txt:2", "mixes"});
  WriteText(dir / "calib.txt", "P0: 100 0 20 0 0 100 15 0 0 0 1 nan\n");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"calib.txt:1", "non-finite"});
  WriteText(dir / "calib.txt", "P0: -100 0 20 0 0 100 15 0 0 0 1 0\n");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"calib.txt:1", "focal"});
  // image_2 present but calib.txt has only two rows.
  Spec spec;
  spec.color = true;
  spec.p_rows = 2;
  const fs::path dir2 = WriteSequence(root, "01", spec);
  ExpectIoError([&] { OpenKittiOdometry(dir2); }, {"calib.txt", "P2"});
}

TEST(KittiOdometry, BadPosesAndTimes) {
  const auto root = testing::TempDir("kitti");
  const fs::path dir = WriteSequence(root, "00", Spec{});
  const fs::path poses = root / "poses" / "00.txt";
  const std::string good = "1 0 0 0 0 1 0 0 0 0 1 0\n";
  WriteText(poses, good + "1 0 0 0 0 nan 0 0 0 0 1 0\n" + good);
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"00.txt:2"});
  WriteText(poses, good + good + "2 0 0 0 0 1 0 0 0 0 1 0\n");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"00.txt:3", "rotation"});
  WriteText(poses, good + good);
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"00.txt", "2 poses", "3 frames"});
  WriteText(poses, good + good + good);
  WriteText(dir / "times.txt", "0\n0.1\n");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"times.txt", "2 timestamps"});
  WriteText(dir / "times.txt", "0\n0.1\n0.1\n");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"times.txt:3", "increase"});
}

TEST(KittiOdometry, UndecodableImageAndWrongSizeDepth) {
  const auto root = testing::TempDir("kitti");
  Spec spec;
  spec.gray = false;
  spec.color = true;
  spec.depth = true;
  const fs::path dir = WriteSequence(root, "00", spec);
  WriteText(dir / "image_2" / "000001.png", "this is not a png");
  const auto seq = OpenKittiOdometry(dir);
  EXPECT_NO_THROW(seq->LoadFrame(0));
  ExpectIoError([&] { seq->LoadFrame(1); }, {"image_2", "000001.png", "decode"});
  WriteDepthPng(dir / "depth" / "000002.png", cv::Mat(kH + 1, kW, CV_32FC1, cv::Scalar(1.0f)));
  ExpectIoError([&] { seq->LoadFrame(2); }, {"depth", "000002.png", "expected 40x30"});
  ExpectIoError([&] { seq->LoadGroundTruthDepth(2); }, {"000002.png"});
  // A depth image missing for one frame is found when opening.
  fs::remove(dir / "depth" / "000000.png");
  ExpectIoError([&] { OpenKittiOdometry(dir); }, {"depth", "000000.png", "missing"});
}

TEST(KittiOdometry, TruncatedVelodyneScan) {
  const auto root = testing::TempDir("kitti");
  Spec spec;
  spec.tr = true;
  spec.velodyne = true;
  const fs::path dir = WriteSequence(root, "00", spec);
  WriteText(dir / "velodyne" / "000001.bin", std::string(21, 'x'));
  const auto seq = OpenKittiOdometry(dir);
  EXPECT_TRUE(seq->LoadLidar(0).has_value());
  ExpectIoError([&] { seq->LoadLidar(1); }, {"000001.bin", "multiple of 16"});
}

TEST(KittiOdometry, VelodyneWithoutTrIsIgnoredWithANote) {
  const auto root = testing::TempDir("kitti");
  Spec spec;
  spec.velodyne = true;
  const auto seq = OpenKittiOdometry(WriteSequence(root, "00", spec));
  EXPECT_FALSE(HasChannel(*seq, Channel::kLidar));
  EXPECT_TRUE(HasNote(*seq, "Tr"));
  EXPECT_FALSE(seq->LoadLidar(0).has_value());
}

// Truncated, overwritten and garbled copies of every file the reader touches: each run either
// loads everything or throws IoError; nothing else escapes and nothing crashes.
TEST(KittiOdometry, FuzzedFilesNeverCrash) {
  const auto root = testing::TempDir("kitti");
  Spec spec;
  spec.color = true;
  spec.color_right = true;
  spec.tr = true;
  spec.depth = true;
  spec.velodyne = true;
  const fs::path dir = WriteSequence(root, "00", spec);
  const std::vector<fs::path> files = {dir / "calib.txt",
                                       dir / "times.txt",
                                       root / "poses" / "00.txt",
                                       dir / "image_2" / "000001.png",
                                       dir / "image_3" / "000002.png",
                                       dir / "depth" / "000001.png",
                                       dir / "velodyne" / "000002.bin"};
  std::mt19937 rng(1213);
  int io_errors = 0;
  for (const fs::path& file : files) {
    std::string original;
    {
      std::ifstream in(file, std::ios::binary);
      original.assign(std::istreambuf_iterator<char>(in), {});
    }
    for (int trial = 0; trial < 12; ++trial) {
      std::string bytes = original;
      switch (trial % 3) {
        case 0:  // truncate
          bytes.resize(std::uniform_int_distribution<size_t>(0, bytes.size())(rng));
          break;
        case 1:  // overwrite a few bytes with anything
          for (int k = 0; k < 4 && !bytes.empty(); ++k) {
            bytes[std::uniform_int_distribution<size_t>(0, bytes.size() - 1)(rng)] =
                static_cast<char>(std::uniform_int_distribution<int>(0, 255)(rng));
          }
          break;
        default:  // splice in text that parses badly
          bytes.insert(std::uniform_int_distribution<size_t>(0, bytes.size())(rng),
                       trial % 2 ? " nan 1e999 " : "\nP9: :\n");
      }
      {
        std::ofstream out(file, std::ios::binary | std::ios::trunc);
        out << bytes;
      }
      try {
        const auto seq = OpenKittiOdometry(dir);
        for (size_t i = 0; i < seq->NumFrames(); ++i) {
          const Frame f = seq->LoadFrame(i);
          EXPECT_FALSE(f.gray.empty());
          if (const auto T = seq->GroundTruth(i)) {
            EXPECT_TRUE(T->Matrix().allFinite());
          }
          if (const auto scan = seq->LoadLidar(i)) {
            ProjectLidarToDepth(*scan, *seq->T_cam_lidar(), seq->Camera());
          }
          seq->LoadGroundTruthDepth(i);
        }
      } catch (const IoError&) {
        ++io_errors;
      }
    }
    std::ofstream(file, std::ios::binary | std::ios::trunc) << original;
  }
  EXPECT_GT(io_errors, 0);
  EXPECT_NO_THROW(OpenKittiOdometry(dir));
}

TEST(KittiOdometry, RealSequence00) {
  const fs::path dir = testing::SharedData("kitti-odometry/sequences/00");
  HSDSLAM_REQUIRE_DATA(dir);
  const auto seq = OpenKittiOdometry(dir);
  ASSERT_EQ(seq->NumFrames(), 160u);
  const auto cam = seq->Camera();
  EXPECT_EQ(cam.width(), 1241);
  EXPECT_EQ(cam.height(), 376);
  EXPECT_DOUBLE_EQ(cam.fx(), 718.856);
  EXPECT_DOUBLE_EQ(cam.cx(), 607.1928);
  // The recorded spacing is 0.1036 s: KITTI's nominal 10 Hz is really about 9.65 Hz.
  std::cout << "[ measured ] kitti-odometry 00 rate from times.txt: " << seq->RateHz() << " Hz\n";
  EXPECT_GT(seq->RateHz(), 9.6);
  EXPECT_LT(seq->RateHz(), 9.7);
  EXPECT_FALSE(HasNote(*seq, "10 Hz"));
  EXPECT_TRUE(HasChannel(*seq, Channel::kGroundTruth));
  EXPECT_FALSE(HasChannel(*seq, Channel::kColor));
  const double len = PathLength(*seq);
  std::cout << "[ measured ] kitti-odometry 00 ground-truth path length: " << len << " m\n";
  EXPECT_GT(len, 110.0);
  EXPECT_LT(len, 125.0);
  const Frame f = seq->LoadFrame(159);
  EXPECT_EQ(f.gray.cols, 1241);
  EXPECT_EQ(f.name, "000159");
}

TEST(KittiOdometry, RealSequence06) {
  const fs::path dir = testing::SharedData("kitti-odometry/sequences/06");
  HSDSLAM_REQUIRE_DATA(dir);
  const auto seq = OpenKittiOdometry(dir);
  ASSERT_EQ(seq->NumFrames(), 51u);
  EXPECT_EQ(seq->Camera().width(), 1226);
  EXPECT_EQ(seq->Camera().height(), 370);
  EXPECT_DOUBLE_EQ(seq->Camera().fx(), 707.0912);
  EXPECT_EQ(seq->RateHz(), 10.0);
  EXPECT_TRUE(HasNote(*seq, "10 Hz assumed"));
  // The last pose line has no newline: all 51 poses must be there.
  ASSERT_TRUE(seq->GroundTruth(50).has_value());
  const double len = PathLength(*seq);
  std::cout << "[ measured ] kitti-odometry 06 ground-truth path length: " << len << " m\n";
  EXPECT_GT(len, 55.0);
  EXPECT_LT(len, 65.0);
}

}  // namespace
}  // namespace hsdslam::io
