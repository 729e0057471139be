// hsdslam eval-surface: accuracy and completeness of a reconstructed model against a reference
// cloud.
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <nlohmann/json.hpp>
#include <vector>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/json_file.h"
#include "eval/surface_metrics.h"
#include "io/error.h"
#include "io/ply.h"

namespace hsdslam::app {

namespace {

struct EvalSurfaceArgs {
  std::string est;
  std::string ref;
  double voxel = 0.1;
  std::string align = "none";
  double max_dist = 0.0;
  double threshold = 0.1;
  std::string icp_method = "plane";
  double icp_max_corr = 0.5;
  int icp_iterations = 50;
  double icp_trim = 0.9;
  std::string json;
};

std::vector<geometry::Vec3> ReadPoints(const std::filesystem::path& file) {
  const io::PointCloud cloud = io::ReadPly(file);  // rejects non-finite vertices, naming the file
  if (cloud.size() == 0) throw io::IoError(file, "the PLY file has no points");
  std::vector<geometry::Vec3> points;
  points.reserve(cloud.size());
  for (const Eigen::Vector3f& p : cloud.points) points.push_back(p.cast<double>());
  return points;
}

int RunEvalSurface(const EvalSurfaceArgs& args) {
  eval::SurfaceEvalOptions options;
  options.voxel_m = args.voxel;
  options.alignment = eval::ParseSurfaceAlignment(args.align);
  options.max_dist_m = args.max_dist;
  options.threshold_m = args.threshold;
  options.icp.method = eval::ParseIcpMethod(args.icp_method);
  options.icp.max_correspondence_m = args.icp_max_corr;
  options.icp.max_iterations = args.icp_iterations;
  options.icp.trim_fraction = args.icp_trim;
  options.Check();  // before reading possibly large files
  const std::vector<geometry::Vec3> est = ReadPoints(args.est);
  const std::vector<geometry::Vec3> ref = ReadPoints(args.ref);
  const eval::SurfaceEvaluation ev = eval::EvaluateSurface(est, ref, options);

  std::cout << "model:     " << args.est << "\nreference: " << args.ref << "\n"
            << eval::FormatTable(ev);
  if (ev.alignment == eval::SurfaceAlignment::kIcp && !ev.icp.converged) {
    std::cerr << "note: ICP stopped after " << ev.icp.iterations
              << " iterations without converging; raise --icp-iterations or check the input\n";
  }
  if (!args.json.empty()) {
    nlohmann::json j = eval::ToJson(ev);
    j["est_file"] = args.est;
    j["ref_file"] = args.ref;
    if (ev.alignment == eval::SurfaceAlignment::kIcp) {
      j["align"]["max_correspondence_m"] = options.icp.max_correspondence_m;
      j["align"]["trim_fraction"] = options.icp.trim_fraction;
    }
    WriteJsonFile(args.json, j);
    std::cout << "wrote " << args.json << "\n";
  }
  return 0;
}

}  // namespace

void AddEvalSurfaceCommand(CLI::App& app) {
  auto args = std::make_shared<EvalSurfaceArgs>();
  auto* sub = app.add_subcommand(
      "eval-surface",
      "Surface accuracy (model -> reference nearest-neighbour distance: mean, median, RMSE) and "
      "completeness (reference -> model) of a reconstructed point cloud");
  sub->add_option("--est", args->est, "Reconstructed model (PLY, binary or ASCII)")->required();
  sub->add_option("--ref", args->ref, "Reference cloud, e.g. the ground-truth surface (PLY)")
      ->required();
  sub->add_option("--voxel", args->voxel,
                  "Voxel edge in metres; both clouds keep one point (the centroid) per voxel "
                  "before anything is measured; 0 = no downsampling")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  sub->add_option("--align", args->align,
                  "Rigid alignment of the model onto the reference first: none, or icp "
                  "(trimmed ICP, see --icp-method)")
      ->check(CLI::IsMember({"none", "icp"}))
      ->capture_default_str();
  sub->add_option("--max-dist", args->max_dist,
                  "Accuracy distances above this (metres) are outliers: left out of the "
                  "statistics and reported as a fraction; 0 = no cap")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  sub->add_option("--threshold", args->threshold,
                  "Completeness = fraction of reference points whose nearest model point is "
                  "within this many metres")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--icp-method", args->icp_method,
                  "ICP: plane (point-to-plane along normals estimated from the reference; "
                  "robust to the two clouds being sampled differently) or point (point-to-point)")
      ->check(CLI::IsMember({"plane", "point"}))
      ->capture_default_str();
  sub->add_option("--icp-max-corr", args->icp_max_corr,
                  "ICP: largest distance in metres of a correspondence (bounds the initial "
                  "misalignment)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--icp-iterations", args->icp_iterations, "ICP: most iterations")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  sub->add_option("--icp-trim", args->icp_trim,
                  "ICP: fraction of the closest correspondences used in each iteration")
      ->check(CLI::Range(0.01, 1.0))
      ->capture_default_str();
  sub->add_option("--json", args->json,
                  "Write the metrics as JSON (accuracy.mean, accuracy.median, accuracy.rmse, "
                  "completeness.mean, completeness.fraction, points.est, points.ref, align)");
  sub->footer(
      "Examples:\n"
      "  hsdslam eval-surface --est out/map.ply --ref street/surface.ply --voxel 0.1\n"
      "  hsdslam eval-surface --est map.ply --ref lidar.ply --align icp --max-dist 1.0 "
      "--json surface.json");
  sub->callback([args] { RunCommand([args] { return RunEvalSurface(*args); }); });
}

}  // namespace hsdslam::app
