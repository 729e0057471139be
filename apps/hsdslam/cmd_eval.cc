// hsdslam eval: trajectory accuracy of an estimate against ground truth.
#include <fmt/format.h>

#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/json_file.h"
#include "eval/plot.h"
#include "eval/trajectory_metrics.h"
#include "io/error.h"

namespace hsdslam::app {

namespace {

struct EvalArgs {
  std::string gt;
  std::string est;
  std::string format = "auto";
  std::string align = "se3";
  int delta = 1;
  double max_dt = 0.01;
  std::string json;
  std::string plot;
};

int RunEval(const EvalArgs& args) {
  eval::TrajectoryEvalOptions options;
  options.alignment = eval::ParseAlignment(args.align);
  options.rpe_delta = args.delta;
  options.max_dt = args.max_dt;
  const eval::TrajectoryFiles files =
      eval::ReadTrajectoryFiles(args.gt, args.est, eval::ParseFileFormat(args.format));
  if (!files.note.empty()) std::cerr << "note: " << files.note << "\n";
  options.association = files.association;
  const eval::TrajectoryEvaluation ev = eval::EvaluateTrajectory(files.gt, files.est, options);

  std::cout << "ground truth: " << args.gt << "\nestimate:     " << args.est << "\n"
            << eval::FormatTable(ev);
  if (ev.association == eval::Association::kByTimestamp) {
    std::cout << "(timestamp association, |dt| <= " << options.max_dt << " s)\n";
  }

  if (!args.json.empty()) {
    nlohmann::json j = eval::ToJson(ev);
    j["gt_file"] = args.gt;
    j["est_file"] = args.est;
    j["max_dt"] = options.max_dt;
    WriteJsonFile(args.json, j);
    std::cout << "wrote " << args.json << "\n";
  }
  if (!args.plot.empty()) {
    eval::TrajectoryPlotData data;
    data.est_aligned = ev.ate.aligned_est_positions;
    data.errors_m = ev.ate.errors;
    data.distance_m = ev.gt_distance_m;
    data.gt = ev.gt_positions;
    eval::TrajectoryPlotOptions plot_options;
    plot_options.title = std::filesystem::path(args.est).filename().string() + " vs " +
                         std::filesystem::path(args.gt).filename().string() + "  (ATE RMSE " +
                         fmt::format("{:.4g}", ev.ate.stats.rmse) + " m, " +
                         eval::AlignmentName(ev.ate.alignment) + " alignment)";
    eval::WriteTrajectoryPlot(args.plot, data, plot_options);
    std::cout << "wrote " << args.plot << "\n";
  }
  return 0;
}

}  // namespace

void AddEvalCommand(CLI::App& app) {
  auto args = std::make_shared<EvalArgs>();
  auto* sub = app.add_subcommand(
      "eval",
      "Trajectory accuracy: ATE after Umeyama alignment, RPE, and the KITTI devkit's t_rel/r_rel");
  sub->add_option("--gt", args->gt, "Ground-truth trajectory (KITTI or TUM)")->required();
  sub->add_option("--est", args->est, "Estimated trajectory (KITTI or TUM)")->required();
  sub->add_option("--format", args->format,
                  "File format: auto (by content), kitti (12/13 numbers a line, associated by "
                  "index) or tum (t tx ty tz qx qy qz qw, associated by timestamp)")
      ->check(CLI::IsMember({"auto", "kitti", "tum"}))
      ->capture_default_str();
  sub->add_option("--align", args->align,
                  "Alignment of the estimate onto the ground truth before ATE: se3, sim3 "
                  "(monocular; the relative metrics then use the scaled estimate) or none")
      ->check(CLI::IsMember({"se3", "sim3", "none"}))
      ->capture_default_str();
  sub->add_option("--delta", args->delta, "RPE frame delta between the poses of a pair")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--max-dt", args->max_dt,
                  "Largest |t_gt - t_est| in seconds for timestamp association")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  sub->add_option("--json", args->json,
                  "Write the metrics as JSON (ate.rmse, rpe.trans_rmse, kitti.t_rel, ...)");
  sub->add_option("--plot", args->plot,
                  "Write a PNG: top view of the aligned estimate over the ground truth and the "
                  "ATE error along the path");
  sub->footer(
      "KITTI t_rel is in %, r_rel in deg/100 m, averaged over all (start, length) pairs of\n"
      "100..800 m from every 10th frame; they need a ground-truth path longer than 100 m.\n\n"
      "Examples:\n"
      "  hsdslam eval --gt poses/00.txt --est results/00.txt --json eval.json --plot eval.png\n"
      "  hsdslam eval --gt groundtruth.txt --est traj.tum --format tum --max-dt 0.02\n"
      "  hsdslam eval --gt poses/00.txt --est mono.txt --align sim3");
  sub->callback([args] { RunCommand([args] { return RunEval(*args); }); });
}

}  // namespace hsdslam::app
