#include "eval/surface_metrics.h"

#include <algorithm>
#include <cmath>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

namespace hsdslam::eval {
namespace {

using geometry::SE3;
using geometry::Vec3;

// A square grid in the plane z = z0, x and y in [0, n * step).
std::vector<Vec3> PlaneGrid(int nx, int ny, double step, double z0) {
  std::vector<Vec3> points;
  for (int i = 0; i < nx; ++i) {
    for (int j = 0; j < ny; ++j) points.emplace_back(i * step, j * step, z0);
  }
  return points;
}

// Points on the six faces of an axis-aligned box [0,a]x[0,b]x[0,c], uniform by area, with
// Gaussian noise: a scene that constrains all six degrees of freedom.
std::vector<Vec3> NoisyBox(size_t n, double a, double b, double c, double sigma, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::normal_distribution<double> noise(0.0, sigma);
  const double areas[3] = {b * c, a * c, a * b};  // faces normal to x, y, z
  const double total = 2.0 * (areas[0] + areas[1] + areas[2]);
  std::vector<Vec3> points;
  points.reserve(n);
  for (size_t k = 0; k < n; ++k) {
    double pick = u(rng) * total / 2.0;
    int axis = 0;
    while (axis < 2 && pick > areas[axis]) pick -= areas[axis++];
    const bool far_side = u(rng) < 0.5;
    Vec3 p(u(rng) * a, u(rng) * b, u(rng) * c);
    const double extent[3] = {a, b, c};
    p[axis] = far_side ? extent[axis] : 0.0;
    points.push_back(p + Vec3(noise(rng), noise(rng), noise(rng)));
  }
  return points;
}

TEST(SurfaceMetrics, PlaneWithKnownOffsetGivesTheOffset) {
  const std::vector<Vec3> ref = PlaneGrid(60, 60, 0.01, 0.013);
  const std::vector<Vec3> est = PlaneGrid(60, 60, 0.01, 0.063);
  SurfaceEvalOptions options;
  options.voxel_m = 0.0;
  const SurfaceEvaluation ev = EvaluateSurface(est, ref, options);
  EXPECT_NEAR(ev.accuracy.mean, 0.05, 1e-12);
  EXPECT_NEAR(ev.accuracy.median, 0.05, 1e-12);
  EXPECT_NEAR(ev.accuracy.rmse, 0.05, 1e-12);
  EXPECT_NEAR(ev.completeness.mean, 0.05, 1e-12);
  EXPECT_EQ(ev.accuracy.count, 3600u);
  EXPECT_DOUBLE_EQ(ev.completeness_fraction, 1.0);  // 0.05 <= threshold 0.1

  // An independent random sampling of the offset plane against a dense reference: the in-plane
  // part of each distance is at most half a diagonal of the 5 mm grid.
  const std::vector<Vec3> dense = PlaneGrid(201, 201, 0.005, 0.0);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  std::vector<Vec3> sampled;
  for (int k = 0; k < 2000; ++k) sampled.emplace_back(u(rng), u(rng), 0.1);
  const SurfaceEvaluation ev2 = EvaluateSurface(sampled, dense, options);
  EXPECT_GE(ev2.accuracy.mean, 0.1);
  EXPECT_NEAR(ev2.accuracy.mean, 0.1, 1e-4);
  EXPECT_NEAR(ev2.accuracy.median, 0.1, 1e-4);

  // Downsampling keeps a plane a plane: the centroids lie on it, so no distance is below the
  // offset, and the in-plane misfit of the centroids (about 1 cm) adds little.
  options.voxel_m = 0.1;
  const SurfaceEvaluation ev3 = EvaluateSurface(sampled, dense, options);
  EXPECT_GE(ev3.accuracy.min, 0.1 - 1e-12);
  EXPECT_NEAR(ev3.accuracy.mean, 0.1, 3e-3);
  EXPECT_EQ(ev3.ref_points, 121u);  // x, y in [0, 1]: 10 full voxels plus the edge at 1.0
  EXPECT_EQ(ev3.est_points, 100u);
}

TEST(SurfaceMetrics, DistanceCapReportsTheOutlierFraction) {
  const std::vector<Vec3> ref = PlaneGrid(50, 50, 0.02, 0.0);
  std::vector<Vec3> est = PlaneGrid(30, 30, 0.02, 0.05);  // 900 points
  for (int k = 0; k < 100; ++k) est.emplace_back(0.01 * k, 0.3, 2.0);  // 100 far outliers
  SurfaceEvalOptions options;
  options.voxel_m = 0.0;
  options.max_dist_m = 0.5;
  const SurfaceEvaluation ev = EvaluateSurface(est, ref, options);
  EXPECT_NEAR(ev.outlier_fraction, 0.1, 1e-12);
  EXPECT_EQ(ev.accuracy.count, 900u);
  EXPECT_NEAR(ev.accuracy.mean, 0.05, 1e-12);
  EXPECT_NEAR(ev.accuracy_within_threshold, 0.9, 1e-12);

  options.max_dist_m = 0.0;  // no cap: the outliers pull the mean up
  const SurfaceEvaluation uncapped = EvaluateSurface(est, ref, options);
  EXPECT_EQ(uncapped.accuracy.count, 1000u);
  EXPECT_GT(uncapped.accuracy.mean, 0.2);
  EXPECT_DOUBLE_EQ(uncapped.outlier_fraction, 0.0);

  options.max_dist_m = 0.01;  // nothing within the cap is an error, not a silent zero
  EXPECT_THROW(EvaluateSurface(est, ref, options), std::invalid_argument);
}

TEST(SurfaceMetrics, CompletenessDropsByTheMissingFraction) {
  // 100 columns x 50 rows, 1 cm apart; the model lacks columns 70..99.
  const std::vector<Vec3> ref = PlaneGrid(100, 50, 0.01, 0.0);
  std::vector<Vec3> est;
  for (const Vec3& p : ref) {
    if (p.x() < 0.695) est.push_back(p);
  }
  ASSERT_EQ(est.size(), 3500u);
  SurfaceEvalOptions options;
  options.voxel_m = 0.0;
  options.threshold_m = 0.005;  // below the spacing: only the covered columns count
  SurfaceEvaluation full = EvaluateSurface(ref, ref, options);
  EXPECT_DOUBLE_EQ(full.completeness_fraction, 1.0);
  EXPECT_DOUBLE_EQ(full.completeness.mean, 0.0);

  SurfaceEvaluation cut = EvaluateSurface(est, ref, options);
  EXPECT_NEAR(cut.completeness_fraction, 0.7, 1e-12);
  EXPECT_NEAR(cut.accuracy.mean, 0.0, 1e-12);  // what is there is exact
  // Column 69 + k is k cm from the model: mean = 0.01 * (1 + ... + 30) / 100.
  EXPECT_NEAR(cut.completeness.mean, 0.01 * 465.0 / 100.0, 1e-12);

  options.threshold_m = 0.055;  // columns 70..74 are within 5.5 cm of column 69
  cut = EvaluateSurface(est, ref, options);
  EXPECT_NEAR(cut.completeness_fraction, 0.75, 1e-12);
}

TEST(SurfaceMetrics, VoxelDownsampleCountsAndCentroids) {
  // 10 x 10 grid, 0.1 m apart, offset so that no point sits on a voxel face: 0.2 m voxels hold
  // 2 x 2 points each.
  std::vector<Vec3> grid;
  for (int i = 0; i < 10; ++i) {
    for (int j = 0; j < 10; ++j) grid.emplace_back(0.05 + 0.1 * i, 0.05 + 0.1 * j, 0.07);
  }
  const std::vector<Vec3> down = VoxelDownsample(grid, 0.2);
  ASSERT_EQ(down.size(), 25u);
  // First voxel (0,0,0): centroid of (0.05|0.15, 0.05|0.15).
  EXPECT_NEAR((down[0] - Vec3(0.1, 0.1, 0.07)).norm(), 0.0, 1e-12);
  EXPECT_EQ(VoxelDownsample(grid, 0.05).size(), 100u);
  EXPECT_EQ(VoxelDownsample(grid, 10.0).size(), 1u);
  EXPECT_EQ(VoxelDownsample(grid, 0.0).size(), 100u);

  // Negative coordinates round down: -0.01 and 0.01 are in different voxels.
  EXPECT_EQ(VoxelDownsample({Vec3(-0.01, 0, 0), Vec3(0.01, 0, 0)}, 1.0).size(), 2u);

  // The order of the input does not matter.
  std::vector<Vec3> shuffled = grid;
  std::mt19937 rng(3);
  std::shuffle(shuffled.begin(), shuffled.end(), rng);
  const std::vector<Vec3> down2 = VoxelDownsample(shuffled, 0.2);
  ASSERT_EQ(down2.size(), down.size());
  for (size_t i = 0; i < down.size(); ++i) EXPECT_NEAR((down[i] - down2[i]).norm(), 0.0, 1e-15);

  EXPECT_THROW(VoxelDownsample(grid, -1.0), std::invalid_argument);
  EXPECT_THROW(VoxelDownsample({Vec3(1e9, 0, 0)}, 1e-9), std::invalid_argument);
  EXPECT_THROW(VoxelDownsample({Vec3(std::nan(""), 0, 0)}, 0.1), std::invalid_argument);
}

TEST(SurfaceMetrics, NearestNeighboursMatchBruteForce) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> u(-5.0, 5.0);
  std::vector<Vec3> ref(3000);
  std::vector<Vec3> queries(5000);
  for (Vec3& p : ref) p = Vec3(u(rng), u(rng), u(rng));
  for (Vec3& p : queries) p = Vec3(u(rng), u(rng), u(rng));
  const std::vector<double> d = NearestNeighborDistances(queries, ref);
  ASSERT_EQ(d.size(), queries.size());
  for (size_t i = 0; i < queries.size(); i += 7) {
    double best = 1e300;
    for (const Vec3& r : ref) best = std::min(best, (queries[i] - r).norm());
    EXPECT_DOUBLE_EQ(d[i], best) << i;
  }
  EXPECT_EQ(NearestNeighborDistances(queries, ref), d);  // deterministic
  EXPECT_THROW(NearestNeighborDistances(queries, {}), std::invalid_argument);
}

TEST(SurfaceMetrics, IcpRecoversAKnownRigidMotion) {
  const std::vector<Vec3> ref = NoisyBox(20000, 3.0, 2.0, 1.5, 0.002, 1);
  geometry::Vec6 xi;
  xi << 0.03, -0.02, 0.025, 0.012, -0.008, 0.015;  // about 1.2 degrees
  const SE3 T_ref_est_true = SE3::Exp(xi);
  // The model sees the same surface with its own noise, expressed in a moved frame.
  std::mt19937 rng(2);
  std::normal_distribution<double> noise(0.0, 0.001);
  std::vector<Vec3> est;
  for (const Vec3& p : ref) {
    est.push_back(T_ref_est_true.Inverse() * (p + Vec3(noise(rng), noise(rng), noise(rng))));
  }
  IcpOptions icp;
  icp.max_iterations = 100;
  for (const IcpMethod method : {IcpMethod::kPointToPoint, IcpMethod::kPointToPlane}) {
    icp.method = method;
    const IcpResult r = AlignIcp(est, ref, icp);
    const geometry::Vec6 err = (T_ref_est_true.Inverse() * r.T_ref_est).Log();
    const std::string name = IcpMethodName(method);
    RecordProperty(name + "_error_mm", std::to_string(1e3 * err.head<3>().norm()));
    RecordProperty(name + "_error_deg", std::to_string(err.tail<3>().norm() * 180.0 / M_PI));
    EXPECT_LT(err.head<3>().norm(), 1e-3) << IcpMethodName(method);
    EXPECT_LT(err.tail<3>().norm() * 180.0 / M_PI, 0.05) << IcpMethodName(method);
    EXPECT_TRUE(r.converged) << IcpMethodName(method);
    EXPECT_GT(r.iterations, 1);
    EXPECT_GT(r.correspondences, 15000u);
  }

  // Through EvaluateSurface: aligned, the accuracy is at the noise level; unaligned it is not.
  SurfaceEvalOptions options;
  options.voxel_m = 0.0;
  options.alignment = SurfaceAlignment::kIcp;
  options.icp = icp;
  const SurfaceEvaluation aligned = EvaluateSurface(est, ref, options);
  options.alignment = SurfaceAlignment::kNone;
  const SurfaceEvaluation raw = EvaluateSurface(est, ref, options);
  EXPECT_LT(aligned.accuracy.mean, 0.01);
  EXPECT_GT(raw.accuracy.mean, 2.0 * aligned.accuracy.mean);
  EXPECT_EQ(raw.icp.iterations, 0);

  const nlohmann::json j = ToJson(aligned);
  EXPECT_EQ(j["align"]["method"], "icp");
  EXPECT_EQ(j["align"]["iterations"].get<int>(), aligned.icp.iterations);
  EXPECT_NEAR(j["align"]["translation"][0].get<double>(),
              aligned.icp.T_ref_est.Translation().x(), 1e-15);
  EXPECT_DOUBLE_EQ(j["accuracy"]["mean"].get<double>(), aligned.accuracy.mean);
  EXPECT_DOUBLE_EQ(j["completeness"]["fraction"].get<double>(), aligned.completeness_fraction);
  EXPECT_EQ(j["points"]["est"].get<size_t>(), est.size());
  EXPECT_NE(FormatTable(aligned).find("converged"), std::string::npos);
}

TEST(SurfaceMetrics, PointToPlaneIcpAlignsIndependentlySampledVoxelClouds) {
  // Model and reference sample the box independently and are downsampled on voxel grids of
  // their own frames, so no point has an exact partner: point-to-plane still finds the motion.
  geometry::Vec6 xi;
  xi << -0.02, 0.03, 0.01, -0.01, 0.006, 0.012;
  const SE3 T_ref_est_true = SE3::Exp(xi);
  const std::vector<Vec3> ref = VoxelDownsample(NoisyBox(60000, 3.0, 2.0, 1.5, 0.001, 4), 0.05);
  std::vector<Vec3> est = NoisyBox(60000, 3.0, 2.0, 1.5, 0.001, 5);
  for (Vec3& p : est) p = T_ref_est_true.Inverse() * p;
  est = VoxelDownsample(est, 0.05);
  IcpOptions icp;
  icp.max_iterations = 100;
  const IcpResult r = AlignIcp(est, ref, icp);
  const geometry::Vec6 err = (T_ref_est_true.Inverse() * r.T_ref_est).Log();
  RecordProperty("error_mm", std::to_string(1e3 * err.head<3>().norm()));
  RecordProperty("error_deg", std::to_string(err.tail<3>().norm() * 180.0 / M_PI));
  RecordProperty("iterations", r.iterations);
  EXPECT_LT(err.head<3>().norm(), 1e-3) << err.transpose();
  EXPECT_LT(err.tail<3>().norm() * 180.0 / M_PI, 0.05) << err.transpose();
  EXPECT_TRUE(r.converged);
}

TEST(SurfaceMetrics, EstimatedNormalsOfAPlane) {
  std::vector<Vec3> plane = PlaneGrid(20, 20, 0.05, 0.3);
  const std::vector<Vec3> normals = EstimateNormals(plane, 8);
  ASSERT_EQ(normals.size(), plane.size());
  for (const Vec3& n : normals) EXPECT_NEAR(std::abs(n.z()), 1.0, 1e-9);
  EXPECT_THROW(EstimateNormals(plane, 2), std::invalid_argument);
  EXPECT_THROW(EstimateNormals({Vec3::Zero(), Vec3::UnitX()}, 3), std::invalid_argument);
}

TEST(SurfaceMetrics, IcpFailsClearlyWhenTheCloudsAreFarApart) {
  const std::vector<Vec3> ref = PlaneGrid(20, 20, 0.05, 0.0);
  const std::vector<Vec3> est = PlaneGrid(20, 20, 0.05, 5.0);
  try {
    AlignIcp(est, ref, IcpOptions());
    FAIL() << "expected std::invalid_argument";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("too far apart"), std::string::npos) << e.what();
  }
}

TEST(SurfaceMetrics, BadInputAndOptionsAreRejected) {
  const std::vector<Vec3> ref = PlaneGrid(5, 5, 0.1, 0.0);
  SurfaceEvalOptions options;
  EXPECT_THROW(EvaluateSurface({}, ref, options), std::invalid_argument);
  EXPECT_THROW(EvaluateSurface(ref, {}, options), std::invalid_argument);
  std::vector<Vec3> nan_cloud = ref;
  nan_cloud[3].y() = std::nan("");
  EXPECT_THROW(EvaluateSurface(nan_cloud, ref, options), std::invalid_argument);
  EXPECT_THROW(EvaluateSurface(ref, nan_cloud, options), std::invalid_argument);

  auto expect_bad = [](const SurfaceEvalOptions& o) {
    EXPECT_THROW(o.Check(), std::invalid_argument);
  };
  SurfaceEvalOptions o;
  EXPECT_NO_THROW(o.Check());
  o.voxel_m = -0.1;
  expect_bad(o);
  o = SurfaceEvalOptions();
  o.threshold_m = 0.0;
  expect_bad(o);
  o = SurfaceEvalOptions();
  o.max_dist_m = std::nan("");
  expect_bad(o);
  o = SurfaceEvalOptions();
  o.alignment = SurfaceAlignment::kIcp;
  o.icp.trim_fraction = 0.0;
  expect_bad(o);
  o.icp = IcpOptions();
  o.icp.max_iterations = 0;
  expect_bad(o);
  o.icp = IcpOptions();
  o.icp.max_correspondence_m = -1.0;
  expect_bad(o);

  EXPECT_EQ(ParseSurfaceAlignment("icp"), SurfaceAlignment::kIcp);
  EXPECT_EQ(ParseSurfaceAlignment("none"), SurfaceAlignment::kNone);
  EXPECT_THROW(ParseSurfaceAlignment("p2p"), std::invalid_argument);
  EXPECT_EQ(ParseIcpMethod("plane"), IcpMethod::kPointToPlane);
  EXPECT_EQ(ParseIcpMethod("point"), IcpMethod::kPointToPoint);
  EXPECT_THROW(ParseIcpMethod("p2l"), std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::eval
