#include "io/kitti_raw.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <iomanip>
#include <numbers>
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

constexpr int kW = 40, kH = 30;
constexpr double kF = 100.0, kCx = 20.0, kCy = 15.0;
const Vec3 kT2(0.06, 0.002, 0.003);  // rectified cam0 -> cam2
const Vec3 kT3(-0.48, 0.001, 0.002);

std::string ProjRow(const Vec3& t) {
  const Eigen::Vector3d p = (Eigen::Matrix3d() << kF, 0, kCx, 0, kF, kCy, 0, 0, 1).finished() * t;
  std::ostringstream s;
  s << std::setprecision(12) << kF << " 0 " << kCx << " " << p.x() << " 0 " << kF << " " << kCy
    << " " << p.y() << " 0 0 1 " << p.z();
  return s.str();
}

std::string MatRow(const geometry::Mat3& R) {
  std::ostringstream s;
  s << std::setprecision(15);
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) s << (r + c ? " " : "") << R(r, c);
  }
  return s.str();
}

std::string VecRow(const Vec3& t) {
  std::ostringstream s;
  s << std::setprecision(15) << t.x() << " " << t.y() << " " << t.z();
  return s.str();
}

void WriteText(const fs::path& file, const std::string& text) {
  fs::create_directories(file.parent_path());
  std::ofstream(file) << text;
}

std::string Name(int k) {
  std::ostringstream s;
  s << std::setw(10) << std::setfill('0') << k;
  return s.str();
}

const geometry::Mat3 kRectR = SO3::Exp(Vec3(0.01, -0.005, 0.002)).Matrix();
const SE3 kT_cam0_velo(SO3((geometry::Mat3() << 0, -1, 0, 0, 0, -1, 1, 0, 0).finished()),
                       Vec3(-0.004, -0.076, -0.27));
const SE3 kT_velo_imu(SO3(), Vec3(-0.81, 0.32, -0.8));

// A drive with frames 0, 1 and 3 (not consecutive), oxts for 0 and 1, LiDAR for 0 and 3 and
// benchmark depth for frame 3.
struct Drive {
  fs::path date_dir, drive_dir;
};

Drive WriteDrive(const fs::path& root) {
  Drive d;
  d.date_dir = root / "2011_01_01";
  d.drive_dir = d.date_dir / "2011_01_01_drive_0007_sync";
  WriteText(d.date_dir / "calib_cam_to_cam.txt",
            "calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 40 30\nR_rect_00: " + MatRow(kRectR) +
                "\nP_rect_00: " + ProjRow(Vec3::Zero()) +
                "\nP_rect_01: " + ProjRow(Vec3(-0.54, 0, 0)) + "\nP_rect_02: " + ProjRow(kT2) +
                "\nP_rect_03: " + ProjRow(kT3) + "\n");
  WriteText(d.date_dir / "calib_velo_to_cam.txt",
            "calib_time: x\nR: " + MatRow(kT_cam0_velo.RotationMatrix()) +
                "\nT: " + VecRow(kT_cam0_velo.Translation()) + "\n");
  WriteText(d.date_dir / "calib_imu_to_velo.txt", "R: " + MatRow(kT_velo_imu.RotationMatrix()) +
                                                      "\nT: " + VecRow(kT_velo_imu.Translation()) +
                                                      "\n");
  const cv::Mat color(kH, kW, CV_8UC3, cv::Scalar(1, 2, 3));
  for (int k : {0, 1, 3}) {
    for (const char* cam : {"image_02", "image_03"}) {
      fs::create_directories(d.drive_dir / cam / "data");
      cv::imwrite((d.drive_dir / cam / "data" / (Name(k) + ".png")).string(), color);
    }
  }
  const std::string stamps =
      "2011-01-01 10:00:00.000000000\n2011-01-01 10:00:00.100000000\n"
      "2011-01-01 10:00:00.200000000\n2011-01-01 10:00:00.300000500\n"
      "2011-01-01 10:00:00.400000000\n";
  WriteText(d.drive_dir / "image_02" / "timestamps.txt", stamps);
  // IMU: at 49 deg north facing north (yaw = 90 deg), then 1e-5 deg further north.
  WriteText(d.drive_dir / "oxts" / "data" / (Name(0) + ".txt"),
            "49.0 8.4 110.0 0 0 1.5707963267948966 1 2 3 4 5 6 7 8 9\n");
  WriteText(d.drive_dir / "oxts" / "data" / (Name(1) + ".txt"),
            "49.00001 8.4 110.0 0 0 1.5707963267948966 1 2 3 4 5 6 7 8 9\n");
  LidarScan scan;
  scan.points.emplace_back(10.0f, 0.0f, 0.0f, 0.0f);
  WriteKittiVelodyneBin(d.drive_dir / "velodyne_points" / "data" / (Name(0) + ".bin"), scan);
  WriteKittiVelodyneBin(d.drive_dir / "velodyne_points" / "data" / (Name(3) + ".bin"), scan);
  WriteDepthPng(root / "train" / d.drive_dir.filename() / "proj_depth" / "groundtruth" /
                    "image_02" / (Name(3) + ".png"),
                cv::Mat(kH, kW, CV_32FC1, cv::Scalar(7.0f)));
  return d;
}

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

TEST(KittiRawTimestamp, Parses) {
  EXPECT_EQ(ParseKittiTimestampNs("1970-01-01 00:00:01.5"), 1500000000LL);
  EXPECT_EQ(ParseKittiTimestampNs("1970-01-02 00:00:00"), 86400LL * 1000000000LL);
  const auto a = ParseKittiTimestampNs("2011-09-26 13:02:25.961661696");
  const auto b = ParseKittiTimestampNs("2011-09-26 13:02:26.064785152\r");
  ASSERT_TRUE(a && b);
  EXPECT_EQ(*b - *a, 103123456);
  // 2011-09-26 is day 15243 since the epoch.
  EXPECT_EQ(*a / 1000000000LL, 15243LL * 86400 + 13 * 3600 + 2 * 60 + 25);
  // Across midnight and a month end.
  EXPECT_EQ(*ParseKittiTimestampNs("2011-10-01 00:00:00.0") -
                *ParseKittiTimestampNs("2011-09-30 23:59:59.5"),
            500000000LL);
  for (const char* bad : {"", "2011-09-26", "2011-13-01 00:00:00", "2011-02-30 00:00:00",
                          "2011-09-26 25:00:00", "2011-09-26 13:02:25.", "2011-09-26 13:02:25x"}) {
    EXPECT_FALSE(ParseKittiTimestampNs(bad).has_value()) << bad;
  }
}

TEST(KittiRawOxts, MercatorPosesRelativeToTheFirstPacket) {
  // Facing north (yaw 90 deg), moving north: the IMU's x axis (forward) is the direction of motion.
  const OxtsPacket p0{49.0, 8.4, 110.0, 0.0, 0.0, std::numbers::pi / 2};
  OxtsPacket p1 = p0;
  p1.lat_deg += 1e-5;
  p1.alt_m += 0.5;
  OxtsPacket p2 = p0;
  p2.yaw = 0.0;  // turned to face east
  const auto poses = OxtsToPoses({p0, p1, p2});
  ASSERT_EQ(poses.size(), 3u);
  EXPECT_TRUE(poses[0].Matrix().isIdentity(1e-9));
  // On Mercator with the scale of the first latitude a small step north is R * dlat (radians).
  const double d = 6378137.0 * 1e-5 * std::numbers::pi / 180.0;
  EXPECT_NEAR(poses[1].Translation().x(), d, 1e-4 * d);
  EXPECT_NEAR(poses[1].Translation().y(), 0.0, 1e-6);
  EXPECT_NEAR(poses[1].Translation().z(), 0.5, 1e-6);
  // Facing east after facing north is a right turn: -90 deg about the up axis.
  EXPECT_NEAR(poses[2].Rotation().Log().z(), -std::numbers::pi / 2, 1e-9);
}

TEST(KittiRaw, SyntheticDrive) {
  const auto root = testing::TempDir("raw");
  const Drive d = WriteDrive(root);
  EXPECT_TRUE(LooksLikeKittiRawDrive(d.drive_dir));
  EXPECT_FALSE(LooksLikeKittiRawDrive(d.date_dir));
  const auto seq = OpenKittiRaw(d.drive_dir);
  EXPECT_EQ(seq->Format(), "kitti-raw");
  ASSERT_EQ(seq->NumFrames(), 3u);
  EXPECT_EQ(seq->FrameName(2), "0000000003");
  EXPECT_NEAR(seq->Timestamp(0), 0.0, 1e-12);
  EXPECT_NEAR(seq->Timestamp(2), 0.3000005, 1e-9);
  EXPECT_NEAR(seq->RateHz(), 10.0, 1e-3);
  EXPECT_DOUBLE_EQ(seq->Camera().fx(), kF);
  EXPECT_EQ(seq->Camera().width(), kW);
  EXPECT_NEAR(seq->Baseline(), kT2.x() - kT3.x(), 1e-9);
  EXPECT_EQ(seq->CameraHeight().value_or(0), 1.65);
  for (Channel c : {Channel::kColor, Channel::kRight, Channel::kLidar, Channel::kGroundTruth,
                    Channel::kGroundTruthDepth}) {
    EXPECT_TRUE(HasChannel(*seq, c)) << ChannelName(c);
  }

  const SE3 T_cam_velo = SE3(SO3(), kT2) * SE3(SO3(kRectR), Vec3::Zero()) * kT_cam0_velo;
  ASSERT_TRUE(seq->T_cam_lidar().has_value());
  EXPECT_TRUE(seq->T_cam_lidar()->Matrix().isApprox(T_cam_velo.Matrix(), 1e-9));

  // Ground truth: identity first; the IMU moved forward (its x) by d, seen from the camera.
  ASSERT_TRUE(seq->GroundTruth(0).has_value());
  EXPECT_TRUE(seq->GroundTruth(0)->Matrix().isIdentity(1e-6));
  ASSERT_TRUE(seq->GroundTruth(1).has_value());
  EXPECT_FALSE(seq->GroundTruth(2).has_value());  // frame 3 has no oxts
  const double d_m = 6378137.0 * 1e-5 * std::numbers::pi / 180.0;
  const SE3 T_cam_imu = T_cam_velo * kT_velo_imu;
  const SE3 expected = T_cam_imu * SE3(SO3(), Vec3(d_m, 0, 0)) * T_cam_imu.Inverse();
  EXPECT_TRUE(seq->GroundTruth(1)->Translation().isApprox(expected.Translation(), 1e-4));
  EXPECT_TRUE(seq->GroundTruth(1)->Rotation().Matrix().isIdentity(1e-9));

  const Frame f = seq->LoadFrame(2);
  EXPECT_EQ(f.color.type(), CV_8UC3);
  EXPECT_EQ(f.gray.type(), CV_8UC1);
  EXPECT_EQ(f.right.cols, kW);
  EXPECT_FALSE(f.T_world_cam.has_value());
  EXPECT_TRUE(seq->LoadLidar(0).has_value());
  EXPECT_FALSE(seq->LoadLidar(1).has_value());  // no scan for frame 1
  EXPECT_FALSE(seq->LoadGroundTruthDepth(0).has_value());
  const auto gt = seq->LoadGroundTruthDepth(2);
  ASSERT_TRUE(gt.has_value());
  EXPECT_FLOAT_EQ(gt->at<float>(5, 5), 7.0f);
}

TEST(KittiRaw, BadInputNamesTheFile) {
  const auto root = testing::TempDir("raw");
  const Drive d = WriteDrive(root);
  ExpectIoError([&] { OpenKittiRaw(root / "missing_drive"); }, {"missing_drive", "does not exist"});
  ExpectIoError([&] { OpenKittiRaw(d.date_dir); }, {"not a KITTI raw drive"});

  const fs::path ts = d.drive_dir / "image_02" / "timestamps.txt";
  WriteText(ts, "2011-01-01 10:00:00.0\n2011-01-01 10:00:00.1\n");
  ExpectIoError([&] { OpenKittiRaw(d.drive_dir); }, {"timestamps.txt", "0000000003"});
  WriteText(ts, "2011-01-01 10:00:00.0\nyesterday\n");
  ExpectIoError([&] { OpenKittiRaw(d.drive_dir); }, {"timestamps.txt:2"});
  fs::remove(ts);
  EXPECT_NO_THROW(OpenKittiRaw(d.drive_dir));  // 10 Hz assumed

  const fs::path oxts = d.drive_dir / "oxts" / "data" / (Name(1) + ".txt");
  WriteText(oxts, "49.0 8.4 110.0 0 0\n");
  ExpectIoError([&] { OpenKittiRaw(d.drive_dir); }, {"0000000001.txt:1", "at least 6"});
  WriteText(oxts, "49.0 8.4 110.0 0 nan 0\n");
  ExpectIoError([&] { OpenKittiRaw(d.drive_dir); }, {"0000000001.txt:1", "non-finite"});
  fs::remove(oxts);

  const fs::path calib = d.date_dir / "calib_cam_to_cam.txt";
  std::string text;
  {
    std::ifstream in(calib);
    text.assign(std::istreambuf_iterator<char>(in), {});
  }
  WriteText(calib, "S_rect_02: 40 30\nP_rect_02: 1 2 3\n");
  ExpectIoError([&] { OpenKittiRaw(d.drive_dir); }, {"calib_cam_to_cam.txt:2", "P_rect_02"});
  WriteText(calib, "S_rect_02: 40 30\nP_rect_00: " + ProjRow(Vec3::Zero()) + "\n");
  ExpectIoError([&] { OpenKittiRaw(d.drive_dir); }, {"calib_cam_to_cam.txt", "P_rect_02"});
  fs::remove(calib);
  ExpectIoError([&] { OpenKittiRaw(d.drive_dir); }, {"calib_cam_to_cam.txt", "does not exist"});
  WriteText(calib, text);

  const fs::path velo_calib = d.date_dir / "calib_velo_to_cam.txt";
  WriteText(velo_calib, "R: 2 0 0 0 1 0 0 0 1\nT: 0 0 0\n");
  ExpectIoError([&] { OpenKittiRaw(d.drive_dir); }, {"calib_velo_to_cam.txt:1", "rotation"});
  fs::remove(velo_calib);
  {
    const auto seq = OpenKittiRaw(d.drive_dir);
    EXPECT_FALSE(HasChannel(*seq, Channel::kLidar));
    EXPECT_FALSE(seq->LoadLidar(0).has_value());
    EXPECT_FALSE(seq->Notes().empty());
  }

  // Undecodable image, wrong-size benchmark depth, truncated scan: found when loading.
  WriteText(velo_calib, "R: 1 0 0 0 1 0 0 0 1\nT: 0 0 0\n");
  WriteText(d.drive_dir / "image_02" / "data" / (Name(1) + ".png"), "garbage");
  WriteDepthPng(root / "train" / d.drive_dir.filename() / "proj_depth" / "groundtruth" /
                    "image_02" / (Name(3) + ".png"),
                cv::Mat(kH, kW + 2, CV_32FC1, cv::Scalar(7.0f)));
  WriteText(d.drive_dir / "velodyne_points" / "data" / (Name(3) + ".bin"), std::string(40, 'a'));
  const auto seq = OpenKittiRaw(d.drive_dir);
  ExpectIoError([&] { seq->LoadFrame(1); }, {"0000000001.png", "decode"});
  ExpectIoError([&] { seq->LoadGroundTruthDepth(2); }, {"0000000003.png", "42x30"});
  ExpectIoError([&] { seq->LoadLidar(2); }, {"0000000003.bin", "multiple of 16"});
}

// Truncated, overwritten and garbled copies of every file the reader touches: each run either
// loads everything or throws IoError; nothing else escapes and nothing crashes.
TEST(KittiRaw, FuzzedFilesNeverCrash) {
  const auto root = testing::TempDir("raw");
  const Drive d = WriteDrive(root);
  const std::vector<fs::path> files = {
      d.date_dir / "calib_cam_to_cam.txt",
      d.date_dir / "calib_velo_to_cam.txt",
      d.date_dir / "calib_imu_to_velo.txt",
      d.drive_dir / "image_02" / "timestamps.txt",
      d.drive_dir / "oxts" / "data" / (Name(1) + ".txt"),
      d.drive_dir / "image_02" / "data" / (Name(1) + ".png"),
      d.drive_dir / "velodyne_points" / "data" / (Name(3) + ".bin"),
      root / "train" / d.drive_dir.filename() / "proj_depth" / "groundtruth" / "image_02" /
          (Name(3) + ".png")};
  std::mt19937 rng(20261213);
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
                       trial % 2 ? " nan 1e999 " : "\n:::\n");
      }
      {
        std::ofstream out(file, std::ios::binary | std::ios::trunc);
        out << bytes;
      }
      try {
        const auto seq = OpenKittiRaw(d.drive_dir);
        for (size_t i = 0; i < seq->NumFrames(); ++i) {
          const Frame f = seq->LoadFrame(i);
          EXPECT_FALSE(f.gray.empty());
          if (const auto T = seq->GroundTruth(i)) {
            EXPECT_TRUE(T->Matrix().allFinite());
          }
          if (const auto scan = seq->LoadLidar(i)) {
            if (seq->T_cam_lidar()) ProjectLidarToDepth(*scan, *seq->T_cam_lidar(), seq->Camera());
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
  EXPECT_NO_THROW(OpenKittiRaw(d.drive_dir));
}

TEST(KittiRaw, RealDriveLidarAgreesWithDepthBenchmark) {
  const fs::path drive = testing::SharedData("kitti-raw/2011_09_26/2011_09_26_drive_0001_sync");
  HSDSLAM_REQUIRE_DATA(drive);
  const auto seq = OpenKittiRaw(drive);
  ASSERT_EQ(seq->NumFrames(), 10u);
  const auto cam = seq->Camera();
  EXPECT_EQ(cam.width(), 1242);
  EXPECT_EQ(cam.height(), 375);
  EXPECT_DOUBLE_EQ(cam.fx(), 721.5377);
  EXPECT_DOUBLE_EQ(cam.cx(), 609.5593);
  EXPECT_GT(seq->Baseline(), 0.5);
  EXPECT_LT(seq->Baseline(), 0.55);
  EXPECT_EQ(seq->FrameName(6), "0000000025");
  EXPECT_NEAR(seq->Timestamp(6), 2.577283584, 1e-6);
  std::cout << "[ measured ] kitti-raw rate " << seq->RateHz() << " Hz, baseline "
            << seq->Baseline() << " m\n";
  EXPECT_GT(seq->RateHz(), 9.5);
  EXPECT_LT(seq->RateHz(), 10.0);

  // oxts covers frames 0-4: 5.48 m of travel between packets 0 and 4 (Mercator distance of their
  // lat/lon, computed separately), straight ahead along the camera's z.
  for (size_t i = 0; i < seq->NumFrames(); ++i) {
    EXPECT_EQ(seq->GroundTruth(i).has_value(), i < 5) << i;
  }
  const Vec3 t4 = seq->GroundTruth(4)->Translation();
  std::cout << "[ measured ] kitti-raw camera position at frame 4: " << t4.transpose() << " m\n";
  EXPECT_NEAR(t4.norm(), 5.48, 0.05);
  EXPECT_GT(t4.z(), 5.4);
  EXPECT_LT(std::abs(t4.x()), 0.3);
  EXPECT_LT(std::abs(t4.y()), 0.3);

  ASSERT_TRUE(seq->T_cam_lidar().has_value());
  int frames_with_gt = 0;
  for (size_t i = 0; i < seq->NumFrames(); ++i) {
    const auto gt = seq->LoadGroundTruthDepth(i);
    if (!gt) continue;
    ++frames_with_gt;
    const auto scan = seq->LoadLidar(i);
    ASSERT_TRUE(scan.has_value());
    const cv::Mat proj = ProjectLidarToDepth(*scan, *seq->T_cam_lidar(), cam);
    std::vector<double> rel;
    for (int r = 0; r < proj.rows; ++r) {
      for (int c = 0; c < proj.cols; ++c) {
        const float p = proj.at<float>(r, c), g = gt->at<float>(r, c);
        if (p > 0 && g > 0) rel.push_back(std::abs(p - g) / g);
      }
    }
    ASSERT_GT(rel.size(), 5000u) << seq->FrameName(i);
    std::nth_element(rel.begin(), rel.begin() + static_cast<std::ptrdiff_t>(rel.size() / 2),
                     rel.end());
    const double median = rel[rel.size() / 2];
    const double within_1pc = static_cast<double>(std::count_if(
                                  rel.begin(), rel.end(), [](double x) { return x < 0.01; })) /
                              static_cast<double>(rel.size());
    std::cout << "[ measured ] kitti-raw frame " << seq->FrameName(i) << ": " << rel.size()
              << " pixels with both, median |lidar - gt| / gt = " << median
              << ", within 1%: " << within_1pc << "\n";
    EXPECT_LT(median, 0.05) << seq->FrameName(i);
    // Tighter than the 5% goal: an extrinsic off by 0.5 degree of yaw already fails these.
    EXPECT_LT(median, 0.01) << seq->FrameName(i);
    EXPECT_GT(within_1pc, 0.6) << seq->FrameName(i);
  }
  EXPECT_EQ(frames_with_gt, 5);
}

}  // namespace
}  // namespace hsdslam::io
