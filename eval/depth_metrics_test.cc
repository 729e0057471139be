#include "eval/depth_metrics.h"

#include <cmath>
#include <fstream>
#include <limits>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "io/depth_image.h"
#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::eval {
namespace {

// A 2x2 ground truth: two valid pixels (2 m, 4 m), one without data, one beyond the 80 m cap.
cv::Mat SmallGt() { return (cv::Mat_<float>(2, 2) << 2.f, 0.f, 4.f, 100.f); }

TEST(DepthEvalOptions, CheckRejectsBadValues) {
  DepthEvalOptions o;
  EXPECT_NO_THROW(o.Check());
  o.cap_m = 0.0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.min_depth_m = -1.0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.cap_m = std::numeric_limits<double>::infinity();
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

TEST(DepthMetrics, PerfectPredictionIsExact) {
  const auto r = EvaluateDepthImage(SmallGt(), SmallGt(), {});
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->valid_pixels, 2u);
  EXPECT_DOUBLE_EQ(r->metrics.abs_rel, 0.0);
  EXPECT_DOUBLE_EQ(r->metrics.rmse, 0.0);
  EXPECT_DOUBLE_EQ(r->metrics.a1, 1.0);
}

TEST(DepthMetrics, HandComputedValuesForADoubledPrediction) {
  const cv::Mat pred = SmallGt() * 2.0;
  const auto r = EvaluateDepthImage(pred, SmallGt(), {});
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->valid_pixels, 2u);
  EXPECT_DOUBLE_EQ(r->metrics.abs_rel, 1.0);
  EXPECT_DOUBLE_EQ(r->metrics.sq_rel, (4.0 / 2.0 + 16.0 / 4.0) / 2.0);
  EXPECT_DOUBLE_EQ(r->metrics.rmse, std::sqrt(10.0));
  EXPECT_NEAR(r->metrics.rmse_log, std::log(2.0), 1e-12);
  EXPECT_EQ(r->metrics.a1, 0.0);
  EXPECT_EQ(r->metrics.a2, 0.0);
  EXPECT_EQ(r->metrics.a3, 0.0);  // 1.25^3 = 1.953 < 2

  // 1.3x: outside 1.25, inside 1.25^2.
  const auto r13 = EvaluateDepthImage(SmallGt() * 1.3, SmallGt(), {});
  EXPECT_EQ(r13->metrics.a1, 0.0);
  EXPECT_EQ(r13->metrics.a2, 1.0);
}

TEST(DepthMetrics, MedianScalingRemovesAGlobalScaleAndReportsTheRatio) {
  DepthEvalOptions o;
  o.median_scaling = true;
  const auto r = EvaluateDepthImage(SmallGt() * 2.0, SmallGt(), o);
  ASSERT_TRUE(r.has_value());
  EXPECT_DOUBLE_EQ(r->scale_ratio, 0.5);
  EXPECT_NEAR(r->metrics.abs_rel, 0.0, 1e-12);
  EXPECT_DOUBLE_EQ(r->metrics.a1, 1.0);
}

TEST(DepthMetrics, PredictionIsClampedToTheCapAndInvalidPredictionsIgnored) {
  cv::Mat gt = (cv::Mat_<float>(1, 4) << 50.f, 10.f, 10.f, 10.f);
  cv::Mat pred = (cv::Mat_<float>(1, 4) << 1000.f, 0.f, std::numeric_limits<float>::quiet_NaN(),
                  10.f);
  const auto r = EvaluateDepthImage(pred, gt, {});
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->valid_pixels, 2u);
  EXPECT_NEAR(r->metrics.abs_rel, (30.0 / 50.0 + 0.0) / 2.0, 1e-12);
  // A smaller cap drops the 50 m pixel from the ground truth.
  DepthEvalOptions o;
  o.cap_m = 40.0;
  EXPECT_EQ(EvaluateDepthImage(pred, gt, o)->valid_pixels, 1u);
  // Nothing valid: no result rather than NaN metrics.
  EXPECT_FALSE(EvaluateDepthImage(cv::Mat::zeros(1, 4, CV_32F), gt, {}).has_value());
}

TEST(DepthMetrics, GargCropKeepsOnlyTheLowerCentralBox) {
  // 100 x 200: the crop keeps rows [40, 99) and columns [7, 192).
  cv::Mat gt(100, 200, CV_32F, cv::Scalar(10.f));
  cv::Mat pred = gt.clone();
  pred(cv::Rect(0, 0, 200, 40)).setTo(20.f);  // wrong only above the crop
  pred(cv::Rect(0, 40, 7, 60)).setTo(20.f);   // and left of it
  DepthEvalOptions o;
  EXPECT_GT(EvaluateDepthImage(pred, gt, o)->metrics.abs_rel, 0.1);
  o.garg_crop = true;
  const auto r = EvaluateDepthImage(pred, gt, o);
  EXPECT_EQ(r->valid_pixels, static_cast<size_t>((99 - 40) * (192 - 7)));
  EXPECT_DOUBLE_EQ(r->metrics.abs_rel, 0.0);
}

TEST(DepthMetrics, SmallerPredictionIsResizedNearest) {
  cv::Mat gt(4, 4, CV_32F, cv::Scalar(5.f));
  gt(cv::Rect(0, 0, 2, 4)).setTo(10.f);
  cv::Mat pred = (cv::Mat_<float>(2, 2) << 10.f, 5.f, 10.f, 5.f);
  const auto r = EvaluateDepthImage(pred, gt, {});
  ASSERT_TRUE(r.has_value());
  EXPECT_EQ(r->valid_pixels, 16u);
  EXPECT_DOUBLE_EQ(r->metrics.abs_rel, 0.0);
  EXPECT_THROW(EvaluateDepthImage(cv::Mat(), gt, {}), std::invalid_argument);
  EXPECT_THROW(EvaluateDepthImage(cv::Mat(2, 2, CV_8U), gt, {}), std::invalid_argument);
}

TEST(DepthMetrics, AccumulationAveragesImagesNotPixels) {
  // Image A: 2 pixels at abs_rel 1; image B: 100 pixels at abs_rel 0 -> mean 0.5.
  cv::Mat gt_b(10, 10, CV_32F, cv::Scalar(3.f));
  std::vector<ImageDepthResult> results = {*EvaluateDepthImage(SmallGt() * 2.0, SmallGt(), {}),
                                           *EvaluateDepthImage(gt_b, gt_b, {})};
  results[0].scale_ratio = 2.0;
  results[1].scale_ratio = 4.0;
  const DepthEvaluation ev = Accumulate(results);
  EXPECT_EQ(ev.images, 2u);
  EXPECT_DOUBLE_EQ(ev.mean.abs_rel, 0.5);
  EXPECT_DOUBLE_EQ(ev.mean.a1, 0.5);
  EXPECT_DOUBLE_EQ(ev.ratio_median, 3.0);
  // ratios / median = {2/3, 4/3}: population std 1/3.
  EXPECT_NEAR(ev.ratio_std_over_median, 1.0 / 3.0, 1e-12);
  EXPECT_THROW(Accumulate({}), std::invalid_argument);
}

TEST(DepthMetrics, FoldersMatchByNameAndReportRatios) {
  const auto dir = testing::TempDir("folders");
  const auto gt_dir = dir / "gt";
  const auto pred_dir = dir / "pred";
  std::filesystem::create_directories(gt_dir);
  std::filesystem::create_directories(pred_dir);
  cv::Mat gt(20, 30, CV_32F, cv::Scalar(8.f));
  gt(cv::Rect(0, 0, 30, 5)).setTo(0.f);
  io::WriteDepthPng(gt_dir / "a.png", gt, 256.0);
  io::WriteDepthPng(gt_dir / "b.png", gt * 2.0, 256.0);
  // Predictions at another scale factor (1000) and off by a factor per image.
  io::WriteDepthPng(pred_dir / "a.png", gt * 0.5, 1000.0);
  io::WriteDepthPng(pred_dir / "b.png", gt * 0.5, 1000.0);
  io::WriteDepthPng(pred_dir / "extra.png", gt, 1000.0);

  DepthEvalOptions o;
  o.median_scaling = true;
  const DepthEvaluation ev = EvaluateDepthFolders(pred_dir, gt_dir, 1000.0, 256.0, o);
  EXPECT_EQ(ev.images, 2u);
  ASSERT_EQ(ev.names.size(), 2u);
  EXPECT_EQ(ev.names[0], "a.png");
  EXPECT_NEAR(ev.mean.abs_rel, 0.0, 1e-6);
  EXPECT_NEAR(ev.per_image[0].scale_ratio, 2.0, 1e-6);
  EXPECT_NEAR(ev.per_image[1].scale_ratio, 4.0, 1e-6);
  const nlohmann::json j = ToJson(ev);
  for (const char* key : {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "images",
                          "scale_ratios", "scale_ratio_median", "scale_ratio_std_over_median"}) {
    EXPECT_TRUE(j.contains(key)) << key;
  }
  EXPECT_EQ(j["scale_ratios"].size(), 2u);
  EXPECT_NE(FormatTable(ev).find("abs_rel"), std::string::npos);

  // Without scaling the factor 2 / 4 shows: abs_rel of 0.5 m / 1 m is 0.5 and 0.75.
  o.median_scaling = false;
  const DepthEvaluation raw = EvaluateDepthFolders(pred_dir, gt_dir, 1000.0, 256.0, o);
  EXPECT_NEAR(raw.mean.abs_rel, 0.5 * (0.5 + 0.75), 1e-4);
  EXPECT_FALSE(ToJson(raw).contains("scale_ratios"));
}

TEST(DepthMetrics, FolderErrorsNameTheFile) {
  const auto dir = testing::TempDir("errors");
  const auto gt_dir = dir / "gt";
  const auto pred_dir = dir / "pred";
  std::filesystem::create_directories(gt_dir);
  std::filesystem::create_directories(pred_dir);
  DepthEvalOptions o;
  EXPECT_THROW(EvaluateDepthFolders(dir / "nope", gt_dir, 256, 256, o), io::IoError);
  EXPECT_THROW(EvaluateDepthFolders(pred_dir, gt_dir, 256, 256, o), io::IoError);  // no PNGs
  cv::Mat gt(5, 5, CV_32F, cv::Scalar(3.f));
  io::WriteDepthPng(gt_dir / "0005.png", gt, 256.0);
  try {
    EvaluateDepthFolders(pred_dir, gt_dir, 256, 256, o);
    FAIL() << "missing prediction accepted";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("0005.png"), std::string::npos) << e.what();
  }
  std::ofstream(pred_dir / "0005.png") << "not a png";
  EXPECT_THROW(EvaluateDepthFolders(pred_dir, gt_dir, 256, 256, o), io::IoError);
  // A prediction without a single positive pixel: an error, not NaN metrics.
  io::WriteDepthPng(pred_dir / "0005.png", cv::Mat::zeros(5, 5, CV_32F), 256.0);
  EXPECT_THROW(EvaluateDepthFolders(pred_dir, gt_dir, 256, 256, o), io::IoError);
  EXPECT_THROW(EvaluateDepthFolders(pred_dir, gt_dir, 0.0, 256, o), std::invalid_argument);
}

TEST(DepthMetrics, KittiDepthBenchmarkGroundTruthAgainstItself) {
  const auto gt_dir = testing::SharedData(
      "kitti-raw/train/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_02");
  HSDSLAM_REQUIRE_DATA(gt_dir);
  DepthEvalOptions o;
  o.garg_crop = true;
  const DepthEvaluation ev = EvaluateDepthFolders(gt_dir, gt_dir, 256.0, 256.0, o);
  EXPECT_EQ(ev.images, 5u);
  EXPECT_DOUBLE_EQ(ev.mean.abs_rel, 0.0);
  EXPECT_DOUBLE_EQ(ev.mean.a1, 1.0);
  // The right camera's ground truth as a "prediction": valid, clearly non-zero error.
  const auto right = gt_dir.parent_path() / "image_03";
  const DepthEvaluation lr = EvaluateDepthFolders(right, gt_dir, 256.0, 256.0, o);
  EXPECT_EQ(lr.images, 5u);
  EXPECT_GT(lr.mean.abs_rel, 0.0);
  EXPECT_LT(lr.mean.abs_rel, 1.0);
}

}  // namespace
}  // namespace hsdslam::eval
