#include "depth/onnx_depth_network.h"

#include <cstdlib>
#include <fstream>
#include <limits>
#include <map>
#include <string>

#include <gtest/gtest.h>

#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::depth {
namespace {

std::filesystem::path Model(const std::string& name) {
  return testing::SharedDir() / "models" / name;
}

// A fixed, smooth colour image: a sky-to-road gradient with a few bars, so that the networks see
// structure. Deterministic by construction.
cv::Mat FixedImage(int h, int w) {
  cv::Mat img(h, w, CV_8UC3);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const int bar = ((x / 40) % 3 == 0 && y > h / 3) ? 60 : 0;
      img.at<cv::Vec3b>(y, x) = cv::Vec3b(static_cast<uint8_t>(200 - 150 * y / h),
                                          static_cast<uint8_t>(80 + bar + 100 * x / w),
                                          static_cast<uint8_t>(40 + 180 * y / h));
    }
  }
  return img;
}

// The raw output sampled on a grid of every 16th pixel (12 x 40 = 480 values at 192x640).
std::vector<float> Sample(const cv::Mat& raw) {
  std::vector<float> v;
  for (int y = 8; y < raw.rows; y += 16)
    for (int x = 8; x < raw.cols; x += 16) v.push_back(raw.at<float>(y, x));
  return v;
}

std::filesystem::path ReferenceFile(const std::string& model) {
  return std::filesystem::path(HSDSLAM_SOURCE_DIR) / "depth" / "testdata" / (model + ".ref.txt");
}

// Compares with the stored reference; HSDSLAM_UPDATE_REFERENCE=1 rewrites it from this run.
void CheckAgainstReference(const std::string& model_file) {
  const auto model = Model(model_file);
  HSDSLAM_REQUIRE_DATA(model);
  OnnxDepthNetwork net(DefaultOnnxOptions(model));
  const std::vector<float> got = Sample(net.Forward(net.Preprocess(FixedImage(192, 640))));
  const auto ref_file = ReferenceFile(model_file);
  if (const char* e = std::getenv("HSDSLAM_UPDATE_REFERENCE"); e != nullptr && e[0] == '1') {
    std::ofstream out(ref_file);
    out.precision(9);
    out << got.size() << "\n";
    for (const float f : got) out << f << "\n";
    GTEST_SKIP() << "reference rewritten: " << ref_file;
  }
  std::ifstream in(ref_file);
  ASSERT_TRUE(in) << "missing reference " << ref_file;
  size_t n = 0;
  in >> n;
  ASSERT_EQ(n, got.size());
  for (size_t i = 0; i < n; ++i) {
    float r = 0;
    in >> r;
    ASSERT_NEAR(got[i], r, 1e-4) << "value " << i << " of " << ref_file;
  }
}

TEST(OnnxDepthNetwork, FastDepthMatchesReference) { CheckAgainstReference("fastdepth-nyu.onnx"); }
TEST(OnnxDepthNetwork, PydnetMatchesReference) {
  CheckAgainstReference("pydnetpp-matterport.onnx");
}

TEST(OnnxDepthNetwork, DeterministicAcrossRunsAndBackends) {
  const auto model = Model("fastdepth-nyu.onnx");
  HSDSLAM_REQUIRE_DATA(model);
  OnnxDepthOptions o = DefaultOnnxOptions(model);
  OnnxDepthNetwork a(o);
  o.backend = "default";
  OnnxDepthNetwork b(o);
  const cv::Mat img = FixedImage(375, 1242);
  const NetworkOutput r1 = a.Infer(img);
  const NetworkOutput r2 = a.Infer(img);
  const NetworkOutput r3 = b.Infer(img);
  ASSERT_TRUE(r1.valid);
  EXPECT_EQ(r1.depth.size(), img.size());
  EXPECT_EQ(cv::norm(r1.raw, r2.raw, cv::NORM_INF), 0.0);
  EXPECT_LE(cv::norm(r1.raw, r3.raw, cv::NORM_INF), 1e-4);
  // An indoor model: all depths in a plausible indoor range.
  double lo = 0, hi = 0;
  cv::minMaxLoc(r1.depth, &lo, &hi);
  EXPECT_GT(lo, 0.0);
  EXPECT_LT(hi, 20.0);
}

TEST(OnnxDepthNetwork, CropPoliciesAndOutputKinds) {
  const auto model = Model("fastdepth-nyu.onnx");
  HSDSLAM_REQUIRE_DATA(model);
  const cv::Mat img = FixedImage(375, 1242);
  OnnxDepthOptions o = DefaultOnnxOptions(model);
  o.resize = ResizePolicy::kBottomCrop;
  OnnxDepthNetwork crop(o);
  const NetworkOutput c = crop.Infer(img);
  // 1242/640 scale: the network sees the bottom 1242*192/640 = 373 rows of 375; the top stays 0.
  EXPECT_EQ(c.depth.at<float>(0, 600), 0.0f);
  EXPECT_GT(c.depth.at<float>(374, 600), 0.0f);
  o.resize = ResizePolicy::kStretch;
  o.output = OutputKind::kInverseDepth;
  OnnxDepthNetwork inv(o);
  const NetworkOutput i = inv.Infer(img);
  o.output = OutputKind::kDepth;
  OnnxDepthNetwork dep(o);
  const NetworkOutput d = dep.Infer(img);
  EXPECT_NEAR(i.depth.at<float>(200, 600) * d.depth.at<float>(200, 600), 1.0, 0.02);
  o.output = OutputKind::kDisparity;
  o.baseline = 0.54;
  OnnxDepthNetwork disp(o);
  EXPECT_THROW(disp.Infer(img), std::invalid_argument);  // no fx
  const NetworkOutput s = disp.Infer(img, 721.5);
  // Disparity at network resolution: fx scaled by 640/1242.
  EXPECT_NEAR(s.depth.at<float>(200, 600) * d.depth.at<float>(200, 600),
              721.5 * 640.0 / 1242.0 * 0.54, 0.5);
}

TEST(OnnxDepthNetwork, BadModelsFailBeforeTheRun) {
  const auto dir = testing::TempDir("onnx");
  OnnxDepthOptions o;
  o.model = dir / "missing.onnx";
  try {
    OnnxDepthNetwork net(o);
    FAIL() << "no throw";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("missing.onnx"), std::string::npos);
  }
  std::ofstream(dir / "corrupt.onnx") << "this is not a protobuf";
  o.model = dir / "corrupt.onnx";
  EXPECT_THROW(OnnxDepthNetwork{o}, io::IoError);
  o.model.clear();
  EXPECT_THROW(o.Check(), std::invalid_argument);

  const auto fast = Model("fastdepth-nyu.onnx");
  const auto pyd = Model("pydnetpp-matterport.onnx");
  HSDSLAM_REQUIRE_DATA(fast);
  o = DefaultOnnxOptions(fast);
  o.input_height = 190;  // not a multiple of 32
  EXPECT_THROW(o.Check(), std::invalid_argument);
  // Without the multiple declared, the trial run catches the unsatisfiable size.
  o = DefaultOnnxOptions(pyd);
  o.size_multiple = 1;
  o.input_height = 160;  // multiple of 32 but not of 64: pydnet++'s concat fails
  EXPECT_THROW(OnnxDepthNetwork{o}, std::invalid_argument);
  o = DefaultOnnxOptions(fast);
  o.output_index = 3;
  EXPECT_THROW(OnnxDepthNetwork{o}, std::invalid_argument);
  o = DefaultOnnxOptions(fast);
  o.target = "vulkan";
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o.target = "cpu";
  o.output = OutputKind::kDisparity;  // without a baseline
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

TEST(OnnxDepthNetwork, NanOutputMarksTheFrameInvalid) {
  const auto fast = Model("fastdepth-nyu.onnx");
  HSDSLAM_REQUIRE_DATA(fast);
  OnnxDepthNetwork net(DefaultOnnxOptions(fast));
  cv::Mat raw = net.Forward(net.Preprocess(FixedImage(192, 640)));
  const NetworkOutput ok = net.Postprocess(raw, cv::Size(1242, 375), 0.0);
  EXPECT_TRUE(ok.valid);
  EXPECT_GT(cv::countNonZero(ok.depth), 1242 * 375 / 2);
  raw.at<float>(17, 33) = std::numeric_limits<float>::quiet_NaN();
  const NetworkOutput r = net.Postprocess(raw, cv::Size(1242, 375), 0.0);
  EXPECT_FALSE(r.valid);
  EXPECT_EQ(cv::countNonZero(r.depth), 0);
}

TEST(OnnxDepthNetwork, MetadataSetsTheOptionsAndBadValuesNameTheKey) {
  OnnxDepthOptions o;
  const std::map<std::string, std::string> meta = {
      {"hsdslam.input_height", "96"},      {"hsdslam.input_width", "320"},
      {"hsdslam.output", "inverse-depth"}, {"hsdslam.mean", "0.45,0.4,0.35"},
      {"hsdslam.std", "0.2,0.2,0.25"},     {"hsdslam.metric", "true"},
      {"hsdslam.max_depth", "80"},         {"other.key", "ignored"}};
  ApplyOnnxMetadata(meta, "m.onnx", o);
  EXPECT_EQ(o.input_height, 96);
  EXPECT_EQ(o.input_width, 320);
  EXPECT_EQ(o.output, OutputKind::kInverseDepth);
  EXPECT_DOUBLE_EQ(o.mean[2], 0.35);
  EXPECT_DOUBLE_EQ(o.stddev[2], 0.25);
  EXPECT_TRUE(o.metric);
  EXPECT_DOUBLE_EQ(o.max_depth, 80.0);
  try {
    ApplyOnnxMetadata({{"hsdslam.input_width", "wide"}}, "m.onnx", o);
    FAIL() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("m.onnx"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("input_width"), std::string::npos) << e.what();
  }
  EXPECT_THROW(ApplyOnnxMetadata({{"hsdslam.mean", "0.4,0.4"}}, "m.onnx", o),
               std::invalid_argument);
  EXPECT_THROW(ApplyOnnxMetadata({{"hsdslam.output", "metres"}}, "m.onnx", o),
               std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::depth
