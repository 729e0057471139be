// hsdslam eval-depth: single-image depth accuracy of predicted depth maps against ground truth.
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/json_file.h"
#include "eval/depth_metrics.h"
#include "io/error.h"

namespace hsdslam::app {

namespace {

struct EvalDepthArgs {
  std::string pred;
  std::string gt;
  double cap = 80.0;
  bool garg_crop = false;
  bool median_scaling = false;
  double pred_scale = 256.0;
  double gt_scale = 256.0;
  std::string json;
};

int RunEvalDepth(const EvalDepthArgs& args) {
  eval::DepthEvalOptions options;
  options.cap_m = args.cap;
  options.garg_crop = args.garg_crop;
  options.median_scaling = args.median_scaling;
  const eval::DepthEvaluation ev =
      eval::EvaluateDepthFolders(args.pred, args.gt, args.pred_scale, args.gt_scale, options);
  std::cout << "prediction:   " << args.pred << " (value / " << args.pred_scale << " m)\n"
            << "ground truth: " << args.gt << " (value / " << args.gt_scale << " m)\n"
            << "valid pixels: ground truth in (" << options.min_depth_m << ", " << options.cap_m
            << ") m" << (options.garg_crop ? ", Garg crop" : "")
            << "; metrics per image, averaged over images\n"
            << eval::FormatTable(ev);
  for (const std::string& name : ev.skipped) {
    std::cerr << "note: " << name << " has no valid pixel and was left out\n";
  }
  if (!args.json.empty()) {
    nlohmann::json j = eval::ToJson(ev);
    j["cap_m"] = options.cap_m;
    j["garg_crop"] = options.garg_crop;
    j["median_scaling"] = options.median_scaling;
    WriteJsonFile(args.json, j);
    std::cout << "wrote " << args.json << "\n";
  }
  return 0;
}

}  // namespace

void AddEvalDepthCommand(CLI::App& app) {
  auto args = std::make_shared<EvalDepthArgs>();
  auto* sub = app.add_subcommand(
      "eval-depth",
      "Depth-map accuracy (AbsRel, SqRel, RMSE, RMSE_log, delta < 1.25^k) against ground truth");
  sub->add_option("--pred", args->pred, "Folder of predicted depth maps (16-bit PNG)")->required();
  sub->add_option("--gt", args->gt,
                  "Folder of ground-truth depth maps (16-bit PNG, 0 = no data); each one needs "
                  "a prediction of the same file name")
      ->required();
  sub->add_option("--cap", args->cap,
                  "Largest ground-truth depth used, metres; predictions are "
                  "clamped to it")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_flag("--garg-crop", args->garg_crop, "Evaluate only inside the Eigen-split Garg crop");
  sub->add_flag("--median-scaling", args->median_scaling,
                "Scale each prediction by median(gt) / median(pred) (monocular, unknown scale)");
  sub->add_option("--pred-scale", args->pred_scale, "PNG value per metre of the predictions")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--gt-scale", args->gt_scale, "PNG value per metre of the ground truth")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--json", args->json,
                  "Write the metrics as JSON (abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3, "
                  "images, scale_ratios)");
  sub->footer(
      "Examples:\n"
      "  hsdslam eval-depth --pred out/depth --gt proj_depth/groundtruth/image_02 --garg-crop\n"
      "  hsdslam eval-depth --pred out/depth --gt gt/ --median-scaling --cap 80 --json depth.json\n"
      "  hsdslam eval-depth --pred tum_pred/ --gt tum/depth --gt-scale 5000 --cap 10");
  sub->callback([args] { RunCommand([args] { return RunEvalDepth(*args); }); });
}

}  // namespace hsdslam::app
