#include "sparse/pose_graph.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

namespace hsdslam::sparse {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;
using geometry::Vec6;

// Camera poses T_cam_world on a circle of radius 10 m, looking along the tangent.
std::map<uint64_t, SE3> Circle(int n) {
  std::map<uint64_t, SE3> out;
  for (int k = 0; k < n; ++k) {
    const double a = 2.0 * M_PI * k / n;
    const SE3 T_world_cam(SO3::Exp(Vec3(0, -a, 0)), Vec3(10 * std::cos(a), 0, 10 * std::sin(a)));
    out[k] = T_world_cam.Inverse();
  }
  return out;
}

double PositionRmse(const std::map<uint64_t, SE3>& a, const std::map<uint64_t, SE3>& b) {
  double s = 0;
  for (const auto& [id, T] : a) {
    s += (T.Inverse().Translation() - b.at(id).Inverse().Translation()).squaredNorm();
  }
  return std::sqrt(s / a.size());
}

TEST(PoseGraph, LoopEdgeRemovesMostOfTheDriftOfAPerturbedChain) {
  const int n = 40;
  const auto truth = Circle(n);
  // Odometry with a small systematic bias plus noise: the chain drifts; the loop edge is exact.
  std::mt19937 rng(3);
  std::normal_distribution<double> noise(0.0, 0.002);
  std::vector<PoseGraphEdge> edges;
  std::map<uint64_t, SE3> drifted;
  drifted[0] = truth.at(0);
  for (int k = 1; k < n; ++k) {
    const SE3 T_true = truth.at(k) * truth.at(k - 1).Inverse();  // camera k-1 in camera k
    Vec6 xi;
    for (int d = 0; d < 6; ++d) xi[d] = noise(rng);
    xi[0] += 0.02;   // biased translation
    xi[4] += 0.004;  // biased yaw
    const SE3 T_meas = SE3::Exp(xi) * T_true;
    edges.push_back({static_cast<uint64_t>(k - 1), static_cast<uint64_t>(k), T_meas, 1.0});
    drifted[k] = T_meas * drifted[k - 1];
  }
  edges.push_back({0, static_cast<uint64_t>(n - 1), truth.at(n - 1) * truth.at(0).Inverse(), 1.0});
  auto optimised = drifted;
  const PoseGraphStats stats = OptimizePoseGraph(&optimised, edges, {0}, PoseGraphOptions{});
  const double before = PositionRmse(drifted, truth), after = PositionRmse(optimised, truth);
  EXPECT_GT(before, 0.5);
  EXPECT_LT(after, 0.25 * before) << "before " << before << " after " << after;
  EXPECT_LT(stats.final_cost, stats.initial_cost);
  EXPECT_EQ(stats.edges, n);
  // The fixed vertex does not move.
  EXPECT_LT((optimised.at(0).Translation() - truth.at(0).Translation()).norm(), 1e-12);
}

TEST(PoseGraph, ConsistentMeasurementsAreAFixedPoint) {
  const auto truth = Circle(10);
  std::vector<PoseGraphEdge> edges;
  for (uint64_t k = 1; k < 10; ++k)
    edges.push_back({k - 1, k, truth.at(k) * truth.at(k - 1).Inverse()});
  edges.push_back({0, 9, truth.at(9) * truth.at(0).Inverse()});
  auto poses = truth;
  OptimizePoseGraph(&poses, edges, {0}, PoseGraphOptions{});
  EXPECT_LT(PositionRmse(poses, truth), 1e-9);
}

TEST(PoseGraph, UnknownVertexAndBadOptionsThrow) {
  auto poses = Circle(3);
  EXPECT_THROW(OptimizePoseGraph(&poses, {{0, 7, SE3()}}, {0}, PoseGraphOptions{}),
               std::invalid_argument);
  PoseGraphOptions o;
  o.iterations = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::sparse
