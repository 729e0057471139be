#include "io/lidar.h"

#include <fstream>
#include <limits>

#include <gtest/gtest.h>

#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::io {
namespace {

using geometry::PinholeCamera;
using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

LidarScan MakeScan(std::initializer_list<Eigen::Vector4f> pts) {
  LidarScan s;
  s.points.assign(pts.begin(), pts.end());
  return s;
}

TEST(ProjectLidarToDepth, SyntheticScanLandsOnExpectedPixels) {
  const PinholeCamera cam(100, 80, 50.0, 50.0, 50.0, 40.0);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const LidarScan scan = MakeScan({
      {0.0f, 0.0f, 2.0f, 0.5f},    // -> (50, 40), z 2
      {0.0f, 0.0f, 5.0f, 0.5f},    // same pixel, farther: loses
      {0.4f, 0.2f, 2.0f, 0.1f},    // -> (60, 45)
      {-1.0f, -0.8f, 1.0f, 0.1f},  // -> (0, 0), the corner pixel
      {1.0f, 0.0f, 1.0f, 0.1f},    // -> u = 100: just outside
      {0.0f, 0.0f, -3.0f, 0.1f},   // behind the camera
      {0.0f, 0.0f, 0.05f, 0.1f},   // closer than min_depth
      {nan, 0.0f, 3.0f, 0.1f},     // non-finite
  });
  const cv::Mat d = ProjectLidarToDepth(scan, SE3(), cam);
  ASSERT_EQ(d.type(), CV_32FC1);
  ASSERT_EQ(d.cols, 100);
  ASSERT_EQ(d.rows, 80);
  EXPECT_FLOAT_EQ(d.at<float>(40, 50), 2.0f);
  EXPECT_FLOAT_EQ(d.at<float>(45, 60), 2.0f);
  EXPECT_FLOAT_EQ(d.at<float>(0, 0), 1.0f);
  EXPECT_EQ(cv::countNonZero(d), 3);
}

TEST(ProjectLidarToDepth, AppliesExtrinsics) {
  // KITTI-like mounting: LiDAR x forward, y left, z up; camera z forward, x right, y down;
  // the camera sits 0.3 m below the LiDAR.
  geometry::Mat3 R;
  R << 0, -1, 0, 0, 0, -1, 1, 0, 0;
  const SE3 T_cam_lidar(SO3(R), Vec3(0.0, -0.3, 0.0));
  const PinholeCamera cam(200, 100, 100.0, 100.0, 100.0, 50.0);
  // 10 m ahead, 1 m to the left, 0.2 m up in the LiDAR frame.
  const LidarScan scan = MakeScan({{10.0f, 1.0f, 0.2f, 0.0f}});
  const cv::Mat d = ProjectLidarToDepth(scan, T_cam_lidar, cam);
  // Camera point: x = -1, y = -0.2 - 0.3 = -0.5, z = 10 -> u = 90, v = 45.
  EXPECT_NEAR(d.at<float>(45, 90), 10.0f, 1e-5);
  EXPECT_EQ(cv::countNonZero(d), 1);
}

TEST(ProjectLidarToDepth, RejectsBadArguments) {
  const LidarScan scan;
  EXPECT_THROW(ProjectLidarToDepth(scan, SE3(), PinholeCamera()), std::invalid_argument);
  EXPECT_THROW(ProjectLidarToDepth(scan, SE3(), PinholeCamera(10, 10, 5, 5, 5, 5), -1.0),
               std::invalid_argument);
}

TEST(KittiVelodyneBin, RoundTrips) {
  const auto dir = testing::TempDir("velo");
  const LidarScan scan = MakeScan({{1.5f, -2.25f, 3.0f, 0.75f}, {-7.0f, 0.125f, 0.0f, 0.0f}});
  const auto file = dir / "sub" / "0000000000.bin";
  WriteKittiVelodyneBin(file, scan);
  EXPECT_EQ(std::filesystem::file_size(file), 32u);
  const LidarScan back = ReadKittiVelodyneBin(file);
  ASSERT_EQ(back.points.size(), 2u);
  EXPECT_EQ(back.points[0], scan.points[0]);
  EXPECT_EQ(back.points[1], scan.points[1]);

  WriteKittiVelodyneBin(dir / "empty.bin", LidarScan{});
  EXPECT_TRUE(ReadKittiVelodyneBin(dir / "empty.bin").points.empty());
}

TEST(KittiVelodyneBin, TruncatedFileNamesTheFile) {
  const auto dir = testing::TempDir("velo");
  const auto file = dir / "truncated.bin";
  {
    std::ofstream out(file, std::ios::binary);
    const char bytes[20] = {};
    out.write(bytes, sizeof(bytes));
  }
  try {
    ReadKittiVelodyneBin(file);
    FAIL() << "expected IoError";
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("truncated.bin"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("multiple of 16"), std::string::npos) << e.what();
  }
  try {
    ReadKittiVelodyneBin(dir / "missing.bin");
    FAIL() << "expected IoError";
  } catch (const IoError& e) {
    EXPECT_NE(std::string(e.what()).find("missing.bin"), std::string::npos) << e.what();
  }
}

}  // namespace
}  // namespace hsdslam::io
