#include "eval/depth_metrics.h"

#include <algorithm>
#include <cmath>
#include <sstream>
#include <stdexcept>

#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgproc.hpp>

#include "io/depth_image.h"
#include "io/error.h"
#include "io/timing.h"

namespace hsdslam::eval {

namespace {

void CheckDepthMat(const cv::Mat& m, const char* what) {
  if (m.empty()) throw std::invalid_argument(std::string(what) + " depth map is empty");
  if (m.type() != CV_32FC1) {
    throw std::invalid_argument(std::string(what) + " depth map must be CV_32FC1 metres");
  }
}

}  // namespace

void DepthEvalOptions::Check() const {
  if (!(min_depth_m > 0.0) || !std::isfinite(min_depth_m)) {
    throw std::invalid_argument("DepthEvalOptions: min_depth_m must be positive and finite");
  }
  if (!(cap_m > min_depth_m) || !std::isfinite(cap_m)) {
    throw std::invalid_argument("DepthEvalOptions: cap_m must be finite and above min_depth_m (" +
                                std::to_string(min_depth_m) + "), got " + std::to_string(cap_m));
  }
}

std::optional<ImageDepthResult> EvaluateDepthImage(const cv::Mat& pred_in, const cv::Mat& gt,
                                                   const DepthEvalOptions& options) {
  options.Check();
  CheckDepthMat(pred_in, "predicted");
  CheckDepthMat(gt, "ground-truth");
  cv::Mat pred = pred_in;
  if (pred.size() != gt.size()) {
    // Nearest keeps "no data" zeros from bleeding into valid pixels.
    cv::resize(pred_in, pred, gt.size(), 0, 0, cv::INTER_NEAREST);
  }
  int r0 = 0, r1 = gt.rows, c0 = 0, c1 = gt.cols;
  if (options.garg_crop) {
    // Truncation to int matches the reference implementation's crop box.
    r0 = static_cast<int>(0.40810811 * gt.rows);
    r1 = static_cast<int>(0.99189189 * gt.rows);
    c0 = static_cast<int>(0.03594771 * gt.cols);
    c1 = static_cast<int>(0.96405229 * gt.cols);
  }
  std::vector<double> g;
  std::vector<double> p;
  for (int r = r0; r < r1; ++r) {
    const float* gr = gt.ptr<float>(r);
    const float* pr = pred.ptr<float>(r);
    for (int c = c0; c < c1; ++c) {
      const double gv = gr[c];
      const double pv = pr[c];
      if (!(gv > options.min_depth_m && gv < options.cap_m)) continue;
      if (!std::isfinite(pv) || !(pv > 0.0)) continue;
      g.push_back(gv);
      p.push_back(pv);
    }
  }
  if (g.empty()) return std::nullopt;
  ImageDepthResult result;
  result.valid_pixels = g.size();
  if (options.median_scaling) {
    result.scale_ratio = io::Median(g) / io::Median(p);
    for (double& v : p) v *= result.scale_ratio;
  }
  double abs_rel = 0, sq_rel = 0, sq = 0, sq_log = 0;
  size_t n1 = 0, n2 = 0, n3 = 0;
  for (size_t i = 0; i < g.size(); ++i) {
    const double d = std::clamp(p[i], options.min_depth_m, options.cap_m);
    const double diff = d - g[i];
    abs_rel += std::abs(diff) / g[i];
    sq_rel += diff * diff / g[i];
    sq += diff * diff;
    const double dl = std::log(d) - std::log(g[i]);
    sq_log += dl * dl;
    const double ratio = std::max(d / g[i], g[i] / d);
    if (ratio < 1.25) ++n1;
    if (ratio < 1.25 * 1.25) ++n2;
    if (ratio < 1.25 * 1.25 * 1.25) ++n3;
  }
  const double n = static_cast<double>(g.size());
  DepthMetrics& m = result.metrics;
  m.abs_rel = abs_rel / n;
  m.sq_rel = sq_rel / n;
  m.rmse = std::sqrt(sq / n);
  m.rmse_log = std::sqrt(sq_log / n);
  m.a1 = static_cast<double>(n1) / n;
  m.a2 = static_cast<double>(n2) / n;
  m.a3 = static_cast<double>(n3) / n;
  return result;
}

DepthEvaluation Accumulate(const std::vector<ImageDepthResult>& results) {
  if (results.empty()) throw std::invalid_argument("depth evaluation: no image to average");
  DepthEvaluation ev;
  ev.per_image = results;
  ev.images = results.size();
  // As monodepth2: every image weighs the same, whatever its number of valid pixels.
  DepthMetrics& m = ev.mean;
  for (const ImageDepthResult& r : results) {
    m.abs_rel += r.metrics.abs_rel;
    m.sq_rel += r.metrics.sq_rel;
    m.rmse += r.metrics.rmse;
    m.rmse_log += r.metrics.rmse_log;
    m.a1 += r.metrics.a1;
    m.a2 += r.metrics.a2;
    m.a3 += r.metrics.a3;
  }
  const double n = static_cast<double>(results.size());
  m.abs_rel /= n;
  m.sq_rel /= n;
  m.rmse /= n;
  m.rmse_log /= n;
  m.a1 /= n;
  m.a2 /= n;
  m.a3 /= n;
  std::vector<double> ratios;
  for (const ImageDepthResult& r : results) ratios.push_back(r.scale_ratio);
  ev.ratio_median = io::Median(ratios);
  double sum = 0.0, sum_sq = 0.0;
  for (double r : ratios) {
    const double x = r / ev.ratio_median;
    sum += x;
    sum_sq += x * x;
  }
  const double mean = sum / n;
  ev.ratio_std_over_median = std::sqrt(std::max(0.0, sum_sq / n - mean * mean));
  return ev;
}

DepthEvaluation EvaluateDepthFolders(const std::filesystem::path& pred_dir,
                                     const std::filesystem::path& gt_dir, double pred_scale,
                                     double gt_scale, const DepthEvalOptions& options) {
  options.Check();
  namespace fs = std::filesystem;
  if (!(pred_scale > 0.0) || !(gt_scale > 0.0)) {
    throw std::invalid_argument("depth scales must be positive");
  }
  for (const fs::path& dir : {pred_dir, gt_dir}) {
    if (!fs::exists(dir)) throw io::IoError(dir, "folder does not exist");
    if (!fs::is_directory(dir)) throw io::IoError(dir, "is not a folder");
  }
  std::vector<fs::path> gt_files;
  for (const fs::directory_entry& e : fs::directory_iterator(gt_dir)) {
    if (e.is_regular_file() && e.path().extension() == ".png") gt_files.push_back(e.path());
  }
  std::sort(gt_files.begin(), gt_files.end());
  if (gt_files.empty()) throw io::IoError(gt_dir, "no ground-truth .png files in folder");

  std::vector<ImageDepthResult> results;
  std::vector<std::string> names;
  std::vector<std::string> skipped;
  for (const fs::path& gt_file : gt_files) {
    const fs::path pred_file = pred_dir / gt_file.filename();
    if (!fs::exists(pred_file)) {
      throw io::IoError(pred_file, "no prediction for ground truth " + gt_file.string());
    }
    const cv::Mat gt = io::ReadDepthPng(gt_file, gt_scale);
    const cv::Mat pred = io::ReadDepthPng(pred_file, pred_scale);
    const auto r = EvaluateDepthImage(pred, gt, options);
    if (!r) {
      skipped.push_back(gt_file.filename().string());
      continue;
    }
    results.push_back(*r);
    names.push_back(gt_file.filename().string());
  }
  if (results.empty()) {
    throw io::IoError(gt_dir, "no image has a valid pixel (ground truth in (" +
                                  fmt::format("{}, {}", options.min_depth_m, options.cap_m) +
                                  ") m with a positive prediction)");
  }
  DepthEvaluation ev = Accumulate(results);
  ev.names = std::move(names);
  ev.skipped = std::move(skipped);
  ev.median_scaling = options.median_scaling;
  return ev;
}

nlohmann::json ToJson(const DepthEvaluation& ev) {
  nlohmann::json j;
  j["abs_rel"] = ev.mean.abs_rel;
  j["sq_rel"] = ev.mean.sq_rel;
  j["rmse"] = ev.mean.rmse;
  j["rmse_log"] = ev.mean.rmse_log;
  j["a1"] = ev.mean.a1;
  j["a2"] = ev.mean.a2;
  j["a3"] = ev.mean.a3;
  j["images"] = ev.images;
  j["skipped"] = ev.skipped;
  j["per_image"] = nlohmann::json::array();
  for (size_t i = 0; i < ev.per_image.size(); ++i) {
    const ImageDepthResult& r = ev.per_image[i];
    nlohmann::json item = {{"abs_rel", r.metrics.abs_rel}, {"rmse", r.metrics.rmse},
                           {"a1", r.metrics.a1},           {"valid_pixels", r.valid_pixels}};
    if (i < ev.names.size()) item["name"] = ev.names[i];
    if (ev.median_scaling) item["scale_ratio"] = r.scale_ratio;
    j["per_image"].push_back(item);
  }
  if (ev.median_scaling) {
    nlohmann::json ratios = nlohmann::json::array();
    for (const ImageDepthResult& r : ev.per_image) ratios.push_back(r.scale_ratio);
    j["scale_ratios"] = ratios;
    j["scale_ratio_median"] = ev.ratio_median;
    j["scale_ratio_std_over_median"] = ev.ratio_std_over_median;
  }
  return j;
}

std::string FormatTable(const DepthEvaluation& ev) {
  std::ostringstream out;
  out << fmt::format("images: {}", ev.images);
  if (!ev.skipped.empty()) out << fmt::format(" ({} skipped: no valid pixel)", ev.skipped.size());
  out << "\n";
  if (ev.median_scaling) {
    out << fmt::format("median scaling ratios: median {:.4f}, std/median {:.4f}\n",
                       ev.ratio_median, ev.ratio_std_over_median);
  }
  out << fmt::format("{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}{:>10}\n", "abs_rel", "sq_rel",
                     "rmse", "rmse_log", "a1", "a2", "a3");
  const DepthMetrics& m = ev.mean;
  out << fmt::format("{:>10.4f}{:>10.4f}{:>10.4f}{:>10.4f}{:>10.4f}{:>10.4f}{:>10.4f}\n",
                     m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3);
  return out.str();
}

}  // namespace hsdslam::eval
