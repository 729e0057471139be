#include "io/seven_scenes.h"

#include <gtest/gtest.h>

#include "io/error.h"
#include "io/testing_datasets.h"
#include "tests/testing.h"

namespace hsdslam::io {
namespace {

using hsdslam::testing::IoErrorOf;

namespace fs = std::filesystem;
using testing::WriteText;

TEST(SevenScenes, RealSequence) {
  const fs::path dir = hsdslam::testing::SharedData("7scenes");
  HSDSLAM_REQUIRE_DATA(dir);
  ASSERT_TRUE(LooksLikeSevenScenes(dir));
  const auto seq = OpenSevenScenes(dir);
  EXPECT_EQ(seq->Format(), "7scenes");
  ASSERT_EQ(seq->NumFrames(), 600u);
  EXPECT_EQ(seq->Camera().width(), 640);
  EXPECT_EQ(seq->Camera().height(), 480);
  EXPECT_DOUBLE_EQ(seq->Camera().fx(), 585.0);
  EXPECT_DOUBLE_EQ(seq->Camera().fy(), 585.0);
  EXPECT_DOUBLE_EQ(seq->Camera().cx(), 320.0);
  EXPECT_DOUBLE_EQ(seq->Camera().cy(), 240.0);
  EXPECT_DOUBLE_EQ(seq->RateHz(), 30.0);
  EXPECT_DOUBLE_EQ(seq->Timestamp(90), 3.0);
  EXPECT_EQ(seq->FrameName(7), "frame-000007");
  EXPECT_TRUE(seq->Has(Channel::kDepth));
  EXPECT_TRUE(seq->Has(Channel::kGroundTruth));
  for (size_t i = 0; i < seq->NumFrames(); ++i) {
    ASSERT_TRUE(seq->GroundTruth(i).has_value()) << "frame " << i;
    const Eigen::Matrix3d R = seq->GroundTruth(i)->RotationMatrix();
    ASSERT_NEAR(R.determinant(), 1.0, 1e-9);
  }
  // Measured 4.8445 m (the data sheet says about 4.8 m; summing the raw pose files' translations
  // separately gives 4.84446 m).
  const double length = GroundTruthPathLength(*seq);
  EXPECT_GT(length, 4.80);
  EXPECT_LT(length, 4.89);

  const Frame f = seq->LoadFrame(0);
  EXPECT_EQ(f.color.size(), cv::Size(640, 480));
  EXPECT_EQ(f.gray.type(), CV_8UC1);
  ASSERT_EQ(f.depth.type(), CV_32FC1);
  EXPECT_EQ(f.depth.size(), cv::Size(640, 480));
  // Millimetres -> metres; 65535 ("no data") must not survive as 65.535 m.
  double hi = 0.0;
  int valid = 0;
  for (int r = 0; r < f.depth.rows; ++r) {
    for (int c = 0; c < f.depth.cols; ++c) {
      const float d = f.depth.at<float>(r, c);
      hi = std::max(hi, static_cast<double>(d));
      valid += d > 0;
    }
  }
  EXPECT_LT(hi, 10.0);
  EXPECT_GT(valid, 640 * 480 / 2);
}

TEST(SevenScenes, SyntheticFolder) {
  const fs::path dir = hsdslam::testing::TempDir("scene");
  testing::WriteSevenScenesDataset(dir, 4, /*with_intrinsics=*/false);
  fs::remove(dir / "frame-000003.pose.txt");
  fs::remove(dir / "frame-000002.depth.png");
  WriteText(dir / "frame-000001.color.txt", "not a frame");  // ignored
  const auto seq = OpenSevenScenes(dir);
  ASSERT_EQ(seq->NumFrames(), 4u);
  EXPECT_DOUBLE_EQ(seq->Camera().fx(), 585.0);  // default without camera-intrinsics.txt
  EXPECT_DOUBLE_EQ(seq->Timestamp(3), 0.1);
  EXPECT_FALSE(seq->GroundTruth(3).has_value());
  // The 0.9999-scaled rotation comes back orthonormal with the same angle.
  ASSERT_TRUE(seq->GroundTruth(2).has_value());
  const Eigen::Matrix3d R = seq->GroundTruth(2)->RotationMatrix();
  EXPECT_NEAR((R.transpose() * R - Eigen::Matrix3d::Identity()).norm(), 0.0, 1e-12);
  EXPECT_NEAR(seq->GroundTruth(2)->Rotation().AngleRad(), 0.02, 1e-9);
  EXPECT_NEAR(seq->GroundTruth(2)->Translation().x(), 0.02, 1e-12);
  const Frame f = seq->LoadFrame(1);
  EXPECT_FLOAT_EQ(f.depth.at<float>(5, 5), 1.5f);
  EXPECT_FLOAT_EQ(f.depth.at<float>(0, 0), 0.0f);  // 65535 = no data
  EXPECT_TRUE(seq->LoadFrame(2).depth.empty());
  EXPECT_NEAR(GroundTruthPathLength(*seq), 0.02, 1e-9);
  EXPECT_THROW(seq->LoadFrame(4), std::out_of_range);
}

TEST(SevenScenes, BadInputNamesFile) {
  EXPECT_NE(IoErrorOf([] { OpenSevenScenes("/nonexistent/7s"); }).find("/nonexistent/7s"),
            std::string::npos);
  const fs::path empty = hsdslam::testing::TempDir("empty");
  EXPECT_FALSE(LooksLikeSevenScenes(empty));
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(empty); }).find("no frame-"), std::string::npos);

  const fs::path dir = hsdslam::testing::TempDir("bad");
  testing::WriteSevenScenesDataset(dir, 3);
  const fs::path pose = dir / "frame-000001.pose.txt";
  const std::string good = testing::SevenScenesPose(1, 0.01, 0.9999);
  WriteText(pose, testing::SevenScenesPose(1, 0.01, 1.1));
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find(pose.string() + ": rotation part"),
            std::string::npos);
  std::string nan_pose = good;
  nan_pose.replace(0, nan_pose.find(' '), "nan");
  WriteText(pose, nan_pose);
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find(pose.string() + ":1: non-finite"),
            std::string::npos);
  WriteText(pose, good.substr(0, good.rfind("0.0 0.0 0.0 1.0")));
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find("expected 16 numbers, found 12"),
            std::string::npos);
  WriteText(pose, good + "1\n");
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find(pose.string() + ":5: more than 16"),
            std::string::npos);
  WriteText(pose, "1 0 0 0\n0 1 0 0\n0 0 x 0\n0 0 0 1\n");
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find(pose.string() + ":3: not a number"),
            std::string::npos);
  WriteText(pose, "1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 1 1\n");
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find("last row"), std::string::npos);
  WriteText(pose, good);

  WriteText(dir / "camera-intrinsics.txt", "585 0 320\n0 585 240\n");
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find("camera-intrinsics.txt"),
            std::string::npos);
  WriteText(dir / "camera-intrinsics.txt", "585 0 320\n0 585 240\n0 0 2\n");
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find("not a pinhole matrix"),
            std::string::npos);
  WriteText(dir / "camera-intrinsics.txt", "-585 0 320\n0 585 240\n0 0 1\n");
  EXPECT_NE(IoErrorOf([&] { OpenSevenScenes(dir); }).find("unusable intrinsics"),
            std::string::npos);
  fs::remove(dir / "camera-intrinsics.txt");

  const auto seq = OpenSevenScenes(dir);
  const fs::path color = dir / "frame-000000.color.jpg";
  WriteText(color, "\xff\xd8 truncated jpeg");
  EXPECT_NE(IoErrorOf([&] { seq->LoadFrame(0); }).find(color.string()), std::string::npos);
  const fs::path depth = dir / "frame-000002.depth.png";
  cv::imwrite(depth.string(), cv::Mat(480, 320, CV_16UC1, cv::Scalar(1000)));
  EXPECT_NE(IoErrorOf([&] { seq->LoadFrame(2); }).find(depth.string() + ": depth map is 320x480"),
            std::string::npos);
}

}  // namespace
}  // namespace hsdslam::io
