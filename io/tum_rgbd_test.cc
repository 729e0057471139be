#include "io/tum_rgbd.h"

#include <gtest/gtest.h>

#include "io/error.h"
#include "io/testing_datasets.h"
#include "tests/testing.h"

namespace hsdslam::io {
namespace {

using hsdslam::testing::IoErrorOf;

namespace fs = std::filesystem;
using testing::ReadText;
using testing::WriteText;

TEST(TumRgbd, RealFreiburg1XyzFirst37) {
  const fs::path dir = hsdslam::testing::SharedData("tum-rgbd/rgbd_dataset_freiburg1_xyz_first37");
  HSDSLAM_REQUIRE_DATA(dir);
  ASSERT_TRUE(LooksLikeTumRgbd(dir));
  const auto seq = OpenTumRgbd(dir);
  EXPECT_EQ(seq->Format(), "tum-rgbd");
  ASSERT_EQ(seq->NumFrames(), 37u);
  EXPECT_DOUBLE_EQ(seq->RateHz(), 30.0);
  const auto cam = seq->Camera();
  EXPECT_EQ(cam.width(), 640);
  EXPECT_EQ(cam.height(), 480);
  EXPECT_DOUBLE_EQ(cam.fx(), 517.306);
  EXPECT_DOUBLE_EQ(cam.fy(), 516.469);
  EXPECT_DOUBLE_EQ(cam.cx(), 318.643);
  EXPECT_DOUBLE_EQ(cam.cy(), 255.314);
  EXPECT_DOUBLE_EQ(cam.distortion().k1, 0.2624);
  EXPECT_DOUBLE_EQ(cam.distortion().k3, 1.1633);
  EXPECT_DOUBLE_EQ(seq->Timestamp(0), 1305031102.175304);
  EXPECT_EQ(seq->FrameName(0), "1305031102.175304");
  EXPECT_TRUE(seq->Has(Channel::kDepth));
  EXPECT_TRUE(seq->Has(Channel::kGroundTruth));
  EXPECT_FALSE(seq->Has(Channel::kRight));
  for (size_t i = 0; i < seq->NumFrames(); ++i) {
    EXPECT_TRUE(seq->GroundTruth(i).has_value()) << "frame " << i;
  }
  // No note about frames lacking depth or ground truth: all 37 are associated.
  for (const std::string& note : seq->Notes()) {
    EXPECT_EQ(note.find("have no"), std::string::npos) << note;
  }
  // Measured 0.3861 m; a separate script interpolating groundtruth.txt linearly at the rgb.txt
  // stamps gives 0.38608 m too.
  const double length = GroundTruthPathLength(*seq);
  EXPECT_GT(length, 0.38);
  EXPECT_LT(length, 0.39);

  for (size_t i : {size_t{0}, size_t{36}}) {
    const Frame f = seq->LoadFrame(i);
    EXPECT_EQ(f.index, i);
    ASSERT_EQ(f.color.type(), CV_8UC3);
    ASSERT_EQ(f.gray.type(), CV_8UC1);
    ASSERT_EQ(f.depth.type(), CV_32FC1);
    EXPECT_EQ(f.color.size(), cv::Size(640, 480));
    EXPECT_EQ(f.depth.size(), cv::Size(640, 480));
    ASSERT_TRUE(f.T_world_cam.has_value());
    // An office desk seen by a Kinect: valid depth within the sensor's range on most pixels.
    int valid = 0;
    float lo = 1e9f, hi = 0.0f;
    for (int r = 0; r < f.depth.rows; ++r) {
      for (int c = 0; c < f.depth.cols; ++c) {
        const float d = f.depth.at<float>(r, c);
        if (d <= 0) continue;
        ++valid;
        lo = std::min(lo, d);
        hi = std::max(hi, d);
      }
    }
    EXPECT_GT(lo, 0.3f);
    EXPECT_LT(hi, 10.0f);
    EXPECT_GT(valid, 640 * 480 / 2);
  }
}

TEST(TumRgbd, AssociationAndInterpolation) {
  const fs::path dir = hsdslam::testing::TempDir("rgbd_dataset_freiburg3_synthetic");
  testing::WriteTumDataset(dir, 5);
  // Move the depth of frame 3 to 25 ms after its colour image: beyond the 0.02 s bound.
  std::string depth_txt = ReadText(dir / "depth.txt");
  const std::string old_stamp = testing::Stamp(1000.0 + 3 / 30.0 + 0.005);
  const std::string new_stamp = testing::Stamp(1000.0 + 3 / 30.0 + 0.025);
  depth_txt.replace(depth_txt.find(old_stamp), old_stamp.size(), new_stamp);
  WriteText(dir / "depth.txt", depth_txt);

  const auto seq = OpenTumRgbd(dir);
  ASSERT_EQ(seq->NumFrames(), 5u);
  EXPECT_DOUBLE_EQ(seq->Camera().fx(), 535.4);  // freiburg3 from the folder name
  EXPECT_TRUE(seq->Camera().distortion().IsZero());
  const Frame f2 = seq->LoadFrame(2);
  EXPECT_EQ(f2.depth.size(), cv::Size(640, 480));
  EXPECT_FLOAT_EQ(f2.depth.at<float>(10, 10), 2.0f);  // 10000 / 5000
  EXPECT_FLOAT_EQ(f2.depth.at<float>(0, 0), 0.0f);
  EXPECT_TRUE(seq->LoadFrame(3).depth.empty());
  bool noted = false;
  for (const auto& n : seq->Notes()) noted |= n.find("1 of 5 colour frames have no depth") == 0;
  EXPECT_TRUE(noted);
  // Colour stamps fall between the 100 Hz ground-truth samples: interpolated, x = t - 1000.
  for (size_t i = 0; i < 5; ++i) {
    ASSERT_TRUE(seq->GroundTruth(i).has_value());
    EXPECT_NEAR(seq->GroundTruth(i)->Translation().x(), i / 30.0, 1e-6);
    EXPECT_NEAR(seq->GroundTruth(i)->Translation().y(), 0.5, 1e-9);
  }
  EXPECT_NEAR(GroundTruthPathLength(*seq), 4 / 30.0, 1e-6);
}

TEST(TumRgbd, DefaultIntrinsicsAndOptionalFiles) {
  const fs::path dir = hsdslam::testing::TempDir("plain");
  testing::WriteTumDataset(dir, 2);
  fs::remove(dir / "groundtruth.txt");
  fs::remove(dir / "depth.txt");
  const auto seq = OpenTumRgbd(dir);
  EXPECT_DOUBLE_EQ(seq->Camera().fx(), 525.0);
  EXPECT_FALSE(seq->Has(Channel::kDepth));
  EXPECT_FALSE(seq->Has(Channel::kGroundTruth));
  EXPECT_FALSE(seq->GroundTruth(0).has_value());
  EXPECT_TRUE(seq->LoadFrame(1).depth.empty());
  EXPECT_EQ(GroundTruthPathLength(*seq), 0.0);
  EXPECT_THROW(seq->LoadFrame(2), std::out_of_range);
}

TEST(TumRgbd, BadInputNamesFileAndLine) {
  EXPECT_NE(IoErrorOf([] { OpenTumRgbd("/nonexistent/tum"); }).find("/nonexistent/tum"),
            std::string::npos);
  EXPECT_FALSE(LooksLikeTumRgbd("/nonexistent/tum"));

  const fs::path dir = hsdslam::testing::TempDir("bad");
  testing::WriteTumDataset(dir, 3);
  const std::string rgb = ReadText(dir / "rgb.txt");
  const std::string gt = ReadText(dir / "groundtruth.txt");

  // Line 4 is the second frame (two comment lines first).
  auto replace_line = [](std::string text, int line_no, const std::string& with) {
    size_t begin = 0;
    for (int i = 1; i < line_no; ++i) begin = text.find('\n', begin) + 1;
    return text.replace(begin, text.find('\n', begin) - begin, with);
  };
  WriteText(dir / "rgb.txt", replace_line(rgb, 4, "abc rgb/x.png"));
  EXPECT_NE(IoErrorOf([&] { OpenTumRgbd(dir); }).find("rgb.txt:4: not a finite timestamp"),
            std::string::npos);
  WriteText(dir / "rgb.txt", replace_line(rgb, 4, "1000.5"));
  EXPECT_NE(IoErrorOf([&] { OpenTumRgbd(dir); }).find("rgb.txt:4: expected"), std::string::npos);
  WriteText(dir / "rgb.txt", replace_line(rgb, 4, "nan rgb/x.png"));
  EXPECT_NE(IoErrorOf([&] { OpenTumRgbd(dir); }).find("rgb.txt:4"), std::string::npos);
  WriteText(dir / "rgb.txt", replace_line(rgb, 4, "1000.5 rgb/missing.png"));
  EXPECT_NE(IoErrorOf([&] { OpenTumRgbd(dir); }).find("rgb.txt:4: listed file does not exist"),
            std::string::npos);
  WriteText(dir / "rgb.txt", replace_line(rgb, 4, "10.0 " + rgb.substr(rgb.find("rgb/"), 19)));
  EXPECT_NE(IoErrorOf([&] { OpenTumRgbd(dir); }).find("backwards"), std::string::npos);
  WriteText(dir / "rgb.txt", "# nothing\n");
  EXPECT_NE(IoErrorOf([&] { OpenTumRgbd(dir); }).find("no colour images"), std::string::npos);
  WriteText(dir / "rgb.txt", rgb);

  WriteText(dir / "groundtruth.txt", replace_line(gt, 5, "1000.0 nan 0 0 0 0 0 1"));
  EXPECT_NE(IoErrorOf([&] { OpenTumRgbd(dir); }).find("groundtruth.txt:5"), std::string::npos);
  WriteText(dir / "groundtruth.txt", replace_line(gt, 5, "1000.0 0 0 0 0 0 0 2"));
  EXPECT_NE(IoErrorOf([&] { OpenTumRgbd(dir); }).find("groundtruth.txt:5"), std::string::npos);
  WriteText(dir / "groundtruth.txt", gt);

  // Broken images fail when the frame is loaded, naming the image.
  const auto seq = OpenTumRgbd(dir);
  const fs::path color1 = dir / "rgb" / (testing::Stamp(1000.0 + 1 / 30.0) + ".png");
  WriteText(color1, "not a png");
  EXPECT_NE(IoErrorOf([&] { seq->LoadFrame(1); }).find(color1.string()), std::string::npos);
  const fs::path depth2 = dir / "depth" / (testing::Stamp(1000.0 + 2 / 30.0 + 0.005) + ".png");
  cv::imwrite(depth2.string(), cv::Mat(240, 320, CV_16UC1, cv::Scalar(5000)));
  EXPECT_NE(IoErrorOf([&] { seq->LoadFrame(2); }).find(depth2.string() + ": depth map is 320x240"),
            std::string::npos);
  cv::imwrite(depth2.string(), cv::Mat(480, 640, CV_8UC1, cv::Scalar(50)));
  EXPECT_NE(IoErrorOf([&] { seq->LoadFrame(2); }).find(depth2.string()), std::string::npos);
  const fs::path color0 = dir / "rgb" / (testing::Stamp(1000.0) + ".png");
  cv::imwrite(color0.string(), cv::Mat(100, 100, CV_8UC3, cv::Scalar(1, 2, 3)));
  EXPECT_NE(IoErrorOf([&] { seq->LoadFrame(0); }).find(color0.string() + ": image is 100x100"),
            std::string::npos);
}

}  // namespace
}  // namespace hsdslam::io
