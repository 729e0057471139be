// Single-image depth accuracy in the monodepth2 way: AbsRel, SqRel, RMSE, RMSE_log and the
// delta < 1.25^k ratios over valid ground-truth pixels, optional Garg crop and per-image median
// scaling.
#pragma once

#include <cstddef>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>
#include <opencv2/core.hpp>

namespace hsdslam::eval {

struct DepthEvalOptions {
  double min_depth_m = 1e-3;  // ground truth must exceed this; predictions are clamped to it
  double cap_m = 80.0;        // ground truth must be below this; predictions are clamped to it
  bool garg_crop = false;     // Eigen-split crop of Garg et al.
  bool median_scaling = false;  // per image: pred *= median(gt) / median(pred)

  void Check() const;  // throws std::invalid_argument
};

struct DepthMetrics {
  double abs_rel = 0.0;
  double sq_rel = 0.0;
  double rmse = 0.0;
  double rmse_log = 0.0;
  double a1 = 0.0;
  double a2 = 0.0;
  double a3 = 0.0;
};

struct ImageDepthResult {
  DepthMetrics metrics;
  size_t valid_pixels = 0;
  double scale_ratio = 1.0;  // median(gt) / median(pred) when median scaling is on
};

// Metrics of one image. `pred` and `gt` are CV_32FC1 metres with 0 = no data; a prediction of
// another size is resized to the ground truth's (nearest neighbour). Returns nullopt when no
// pixel is valid (gt in (min, cap), prediction finite and > 0).
std::optional<ImageDepthResult> EvaluateDepthImage(const cv::Mat& pred, const cv::Mat& gt,
                                                   const DepthEvalOptions& options);

struct DepthEvaluation {
  DepthMetrics mean;  // the mean over images of the per-image metrics
  size_t images = 0;  // images that contributed
  std::vector<std::string> names;  // their file names
  std::vector<ImageDepthResult> per_image;
  std::vector<std::string> skipped;  // ground-truth files without a single valid pixel
  bool median_scaling = false;
  double ratio_median = 1.0;
  double ratio_std_over_median = 0.0;  // std(ratios / median), as monodepth2 prints it
};

// Averages per-image results. Throws std::invalid_argument when `results` is empty.
DepthEvaluation Accumulate(const std::vector<ImageDepthResult>& results);

// Every *.png of gt_dir is matched with the file of the same name in pred_dir (a missing
// prediction is an io::IoError naming it). Both hold 16-bit PNGs of metres x scale.
DepthEvaluation EvaluateDepthFolders(const std::filesystem::path& pred_dir,
                                     const std::filesystem::path& gt_dir, double pred_scale,
                                     double gt_scale, const DepthEvalOptions& options);

nlohmann::json ToJson(const DepthEvaluation& evaluation);
std::string FormatTable(const DepthEvaluation& evaluation);

}  // namespace hsdslam::eval
