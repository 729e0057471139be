// Surface accuracy of a reconstructed model against a reference cloud: voxel-grid downsampling,
// optional trimmed ICP (point-to-plane or point-to-point), nearest-neighbour distances
// model -> reference (accuracy) and reference -> model (completeness).
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "eval/trajectory_metrics.h"
#include "geometry/se3.h"

namespace hsdslam::eval {

enum class SurfaceAlignment { kNone, kIcp };

// Parses "none" / "icp"; throws std::invalid_argument otherwise.
SurfaceAlignment ParseSurfaceAlignment(const std::string& name);
std::string SurfaceAlignmentName(SurfaceAlignment alignment);

enum class IcpMethod {
  kPointToPoint,  // closed-form rigid fit (Umeyama) of the pairs
  // Gauss-Newton on the distances along the reference normals (estimated from the reference):
  // points may slide along the surface, so two clouds sampled on different grids (voxel
  // centroids) do not snap onto each other's lattice.
  kPointToPlane,
};

// Parses "point" / "plane"; throws std::invalid_argument otherwise.
IcpMethod ParseIcpMethod(const std::string& name);
std::string IcpMethodName(IcpMethod method);

struct IcpOptions {
  IcpMethod method = IcpMethod::kPointToPlane;
  int max_iterations = 50;
  // Pairs farther apart than this are no correspondences; it bounds the initial misalignment
  // that ICP can absorb.
  double max_correspondence_m = 0.5;
  // Of the pairs within max_correspondence_m, only this fraction with the smallest distances is
  // used (trimmed ICP): the part of the model that the reference does not cover drops out.
  double trim_fraction = 0.9;
  // Stops when one update moves less than both of these.
  double min_step_translation_m = 1e-7;
  double min_step_rotation_rad = 1e-8;
  size_t min_correspondences = 10;
  int normal_neighbors = 12;  // reference points per normal estimate (point-to-plane)

  void Check() const;  // throws std::invalid_argument
};

struct IcpResult {
  geometry::SE3 T_ref_est;  // maps model points onto the reference
  int iterations = 0;
  bool converged = false;  // the last step was below the thresholds
  size_t correspondences = 0;  // pairs used in the last iteration
  // Of those pairs after the last update: point distances (point-to-point) or distances along
  // the reference normals (point-to-plane).
  double rmse = 0.0;
};

struct SurfaceEvalOptions {
  double voxel_m = 0.1;  // voxel edge for downsampling both clouds; 0 = no downsampling
  SurfaceAlignment alignment = SurfaceAlignment::kNone;
  IcpOptions icp;
  // Accuracy distances above this are outliers: left out of the statistics and counted as a
  // fraction. 0 = no cap.
  double max_dist_m = 0.0;
  // Completeness: the fraction of reference points with a model point within this distance.
  double threshold_m = 0.1;

  void Check() const;  // throws std::invalid_argument
};

struct SurfaceEvaluation {
  size_t est_input_points = 0;
  size_t ref_input_points = 0;
  size_t est_points = 0;  // after downsampling
  size_t ref_points = 0;
  double voxel_m = 0.0;
  SurfaceAlignment alignment = SurfaceAlignment::kNone;
  IcpMethod icp_method = IcpMethod::kPointToPlane;
  IcpResult icp;  // identity with 0 iterations when alignment is kNone
  // Model -> reference nearest-neighbour distances (of points within max_dist_m when capped).
  ErrorStats accuracy;
  double max_dist_m = 0.0;
  double outlier_fraction = 0.0;  // model points farther than max_dist_m; 0 when uncapped
  double accuracy_within_threshold = 0.0;  // model points within threshold_m of the reference
  // Reference -> model nearest-neighbour distances, never capped.
  ErrorStats completeness;
  double threshold_m = 0.0;
  double completeness_fraction = 0.0;  // reference points within threshold_m of the model
};

// One point per occupied voxel of edge voxel_m: the centroid of its points, in the order of the
// voxel indices (x, then y, then z), so the output does not depend on the input order.
// voxel_m == 0 returns the input. Throws std::invalid_argument on non-finite points or a voxel
// grid too fine for the extent of the cloud.
std::vector<geometry::Vec3> VoxelDownsample(const std::vector<geometry::Vec3>& points,
                                            double voxel_m);

// For every query the Euclidean distance to its nearest reference point (k-d tree, queries in
// parallel). Throws std::invalid_argument when `reference` is empty.
std::vector<double> NearestNeighborDistances(const std::vector<geometry::Vec3>& queries,
                                             const std::vector<geometry::Vec3>& reference);

// Trimmed ICP of `est` onto `ref` starting from `initial`: nearest-neighbour correspondences,
// then the rigid update of the kept pairs by options.method. Throws std::invalid_argument on
// empty input or too few correspondences at the start.
IcpResult AlignIcp(const std::vector<geometry::Vec3>& est, const std::vector<geometry::Vec3>& ref,
                   const IcpOptions& options,
                   const geometry::SE3& initial = geometry::SE3());

// Unit normal of every point: the direction of least spread of its k nearest neighbours
// (itself included), so its sign is arbitrary. Throws std::invalid_argument for k < 3 or fewer
// than 3 points.
std::vector<geometry::Vec3> EstimateNormals(const std::vector<geometry::Vec3>& points, int k);

// Downsamples both clouds, aligns the model when asked, then measures accuracy and
// completeness. Throws std::invalid_argument on empty clouds or non-finite points.
SurfaceEvaluation EvaluateSurface(const std::vector<geometry::Vec3>& est,
                                  const std::vector<geometry::Vec3>& ref,
                                  const SurfaceEvalOptions& options);

// Nested objects so that "accuracy.mean", "completeness.fraction", "points.est", "align" are
// paths.
nlohmann::json ToJson(const SurfaceEvaluation& evaluation);
std::string FormatTable(const SurfaceEvaluation& evaluation);

}  // namespace hsdslam::eval
