#include "dense/deformation_graph.h"

#include <algorithm>
#include <cmath>
#include <iostream>
#include <limits>
#include <numeric>
#include <random>
#include <stdexcept>
#include <vector>

#include <Eigen/Dense>
#include <gtest/gtest.h>

namespace hsdslam::dense {
namespace {

using Type = DeformationConstraint::Type;

// A 60 m x 3 m strip with a gentle bump, laid down column by column (time = column). The later
// half has drifted by a rigid motion about (30, 0, 0) that grows linearly with time, as odometry
// drift does before a loop closure.
struct DriftedStrip {
  static constexpr int kColumns = 300;
  static constexpr int kRows = 12;
  static constexpr int kDriftStart = 150;
  static constexpr int kEndColumns = 20;  // loop constraints come from the last 4 m
  std::vector<Eigen::Vector3d> truth, drifted, true_normal;
  std::vector<int32_t> time;

  // Odometry drift: each new column adds a small heading (and roll) error about the place where
  // it is laid down, so the drift is a rigid motion per time that grows with time and the drifted
  // strip is a locally rigid arc (~1.8 m and 7 deg off at the end).
  static geometry::SE3 Drift(int column) {
    geometry::SE3 T;
    for (int c = kDriftStart; c < column; ++c) {
      const geometry::SE3 at(geometry::SO3(), Eigen::Vector3d(0.2 * c, 1.5, 0));
      const geometry::SE3 step(geometry::SO3::Exp(Eigen::Vector3d(0.02, 0.0, 0.12) /
                                                  (kColumns - 1 - kDriftStart)),
                               Eigen::Vector3d::Zero());
      T = T * at * step * at.Inverse();
    }
    return T;
  }

  DriftedStrip() {
    for (int c = 0; c < kColumns; ++c) {
      const geometry::SE3 T = Drift(c);
      for (int r = 0; r < kRows; ++r) {
        const double x = 0.2 * c, y = 0.25 * r;
        const Eigen::Vector3d p(x, y, 0.3 * std::sin(x / 5.0));
        const Eigen::Vector3d n = Eigen::Vector3d(-0.06 * std::cos(x / 5.0), 0, 1).normalized();
        truth.push_back(p);
        true_normal.push_back(n);
        drifted.push_back(T.Rotation().Matrix() * p + T.Translation());
        time.push_back(c);
      }
    }
  }

  SurfelMap Map() const {
    SurfelMap map;
    // Rows in a seeded random order per column, as pixels of a frame land in no spatial order:
    // every Nth surfel then spreads over the strip, not along one line (a line of nodes would
    // leave the twist about it free).
    std::vector<size_t> order(truth.size());
    std::iota(order.begin(), order.end(), 0);
    std::mt19937 rng(11);
    for (size_t c = 0; c < order.size(); c += kRows) {
      std::shuffle(order.begin() + c, order.begin() + c + kRows, rng);
    }
    for (size_t i : order) {
      Surfel s;
      s.position = drifted[i].cast<float>();
      s.normal = (Drift(time[i]).RotationMatrix() * true_normal[i]).cast<float>();
      s.radius = 0.1f;
      s.confidence = 20.0f;
      s.t = s.t0 = time[i];
      map.Add(s);
    }
    return map;
  }

  // Loop constraints from the last columns (drifted -> true) plus pins on the old half.
  std::vector<DeformationConstraint> LoopConstraints() const {
    std::vector<DeformationConstraint> out;
    for (size_t i = 0; i < truth.size(); ++i) {
      const int c = time[i], r = static_cast<int>(i) % kRows;
      if (c >= kColumns - kEndColumns && c % 4 == 0 && r % 5 == 0) {
        out.push_back(DeformationConstraint::Point(drifted[i], c, truth[i]));
      }
      if (c < kDriftStart && c % 10 == 5 && r % 5 == 0) {
        out.push_back(DeformationConstraint::Pin(truth[i], c));
      }
    }
    return out;
  }
};

DeformationGraphOptions StripOptions() {
  DeformationGraphOptions o;
  // 144 nodes, one per ~0.4 m; 25 is prime to the 12 rows, so the nodes spread across the strip
  // (nodes on one line would leave the twist about that line free).
  o.node_every_n_surfels = 25;
  return o;
}

// Mean and max distance of every surfel (matched by init time and row order) to the truth.
struct MapError {
  double mean = 0, mean_new = 0, max_old = 0, max_normal_dev = 0, max_normal_angle = 0,
         mean_normal_angle = 0;
};
MapError ErrorToTruth(const SurfelMap& map, const DriftedStrip& strip) {
  // The map's storage order is not the strip's; match each surfel to the nearest true point of
  // its own column.
  MapError e;
  size_t n = 0, n_new = 0;
  map.ForEach([&](const Surfel& s) {
    double best = std::numeric_limits<double>::max();
    size_t best_i = 0;
    const size_t first = static_cast<size_t>(s.t0) * DriftedStrip::kRows;
    for (size_t i = first; i < first + DriftedStrip::kRows; ++i) {
      const double d = (s.position.cast<double>() - strip.truth[i]).norm();
      if (d < best) {
        best = d;
        best_i = i;
      }
    }
    e.mean += best;
    const double cos_angle = std::clamp(
        s.normal.cast<double>().normalized().dot(strip.true_normal[best_i]), -1.0, 1.0);
    e.max_normal_angle = std::max(e.max_normal_angle, std::acos(cos_angle));
    e.mean_normal_angle += std::acos(cos_angle);
    if (s.t0 < DriftedStrip::kDriftStart) {
      e.max_old = std::max(e.max_old, best);
    } else {
      e.mean_new += best;
      ++n_new;
    }
    e.max_normal_dev = std::max(e.max_normal_dev, std::abs(s.normal.cast<double>().norm() - 1.0));
    ++n;
  });
  e.mean /= static_cast<double>(n);
  e.mean_normal_angle /= static_cast<double>(n);
  e.mean_new /= static_cast<double>(std::max<size_t>(n_new, 1));
  return e;
}

std::vector<Surfel> Snapshot(const SurfelMap& map) {
  std::vector<Surfel> out;
  map.ForEach([&](const Surfel& s) { out.push_back(s); });
  return out;
}

TEST(DeformationGraph, OptionsCheck) {
  DeformationGraphOptions o;
  EXPECT_NO_THROW(o.Check());
  o.k = 3;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.candidate_window = 4;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.w_con = 0;
  EXPECT_THROW(DeformationGraph{o}, std::invalid_argument);
  o = {};
  o.max_mean_error_after = std::nan("");
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

TEST(DeformationGraph, ConnectivityIsSequentialInTime) {
  DeformationGraph graph;
  std::vector<Eigen::Vector3d> pos;
  std::vector<int32_t> times;
  for (int i = 0; i < 10; ++i) {
    times.push_back((i * 7) % 10 * 3);  // shuffled times 0..27
    pos.emplace_back(times.back(), 0, 0);
  }
  graph.SetNodes(pos, times);
  ASSERT_EQ(graph.NumNodes(), 10u);
  for (size_t j = 1; j < graph.NumNodes(); ++j) {
    EXPECT_LT(graph.nodes()[j - 1].time, graph.nodes()[j].time);
  }
  EXPECT_EQ(graph.Neighbours(0), (std::vector<int>{1, 2, 3, 4}));
  EXPECT_EQ(graph.Neighbours(1), (std::vector<int>{0, 2, 3, 4}));
  EXPECT_EQ(graph.Neighbours(5), (std::vector<int>{3, 4, 6, 7}));
  EXPECT_EQ(graph.Neighbours(8), (std::vector<int>{5, 6, 7, 9}));
  EXPECT_EQ(graph.Neighbours(9), (std::vector<int>{5, 6, 7, 8}));
  for (size_t j = 0; j < graph.NumNodes(); ++j) EXPECT_EQ(graph.Neighbours(j).size(), 4u);
}

TEST(DeformationGraph, InfluenceWeightsAreNormalisedAndNearest) {
  DeformationGraphOptions o;
  o.candidate_window = 6;
  DeformationGraph graph(o);
  std::vector<Eigen::Vector3d> pos;
  std::vector<int32_t> times;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> u(-5, 5);
  for (int i = 0; i < 40; ++i) {
    pos.emplace_back(u(rng), u(rng), u(rng));
    times.push_back(i * 10);
  }
  graph.SetNodes(pos, times);
  for (int q = 0; q < 50; ++q) {
    const Eigen::Vector3d v(u(rng), u(rng), u(rng));
    const int32_t t = static_cast<int32_t>(rng() % 420);
    const NodeInfluence inf = graph.Influence(v, t);
    ASSERT_EQ(inf.count, 4);
    double sum = 0;
    for (int i = 0; i < 4; ++i) {
      sum += inf.weight[i];
      EXPECT_GE(inf.weight[i], 0.0);
      // Within the window of 6 consecutive nodes around the nearest in time (node j has time
      // 10 j), clamped at the ends.
      const int nearest = std::clamp((t + 4) / 10, 0, 39);  // ties go to the earlier node
      const int start = std::clamp(nearest - 3, 0, 34);
      EXPECT_GE(inf.node[i], start);
      EXPECT_LT(inf.node[i], start + 6);
      for (int j = 0; j < i; ++j) EXPECT_NE(inf.node[i], inf.node[j]);
      if (i > 0) {  // sorted by distance, so the weights do not increase
        EXPECT_GE((v - graph.nodes()[inf.node[i]].g).norm(),
                  (v - graph.nodes()[inf.node[i - 1]].g).norm());
        EXPECT_LE(inf.weight[i], inf.weight[i - 1] + 1e-12);
      }
    }
    EXPECT_NEAR(sum, 1.0, 1e-12);
  }
}

TEST(DeformationGraph, SamplesEveryNthSurfelInTimeOrder) {
  SurfelMap map;
  std::mt19937 rng(3);
  for (int i = 0; i < 1000; ++i) {
    Surfel s;
    s.position = Eigen::Vector3f(static_cast<float>(i % 37), static_cast<float>(i % 11), 2.0f);
    s.t = s.t0 = static_cast<int32_t>(rng() % 500);
    map.Add(s);
  }
  DeformationGraphOptions o;
  o.node_every_n_surfels = 50;
  DeformationGraph graph(o);
  graph.SampleFromMap(map);
  EXPECT_EQ(graph.NumNodes(), 20u);
  for (size_t j = 1; j < graph.NumNodes(); ++j) {
    EXPECT_LE(graph.nodes()[j - 1].time, graph.nodes()[j].time);
  }
  o.max_nodes = 8;
  DeformationGraph capped(o);
  capped.SampleFromMap(map);
  EXPECT_EQ(capped.NumNodes(), 8u);
  DeformationGraph sparse_map;  // 5000 spacing on 1000 surfels still gives k + 1 nodes
  sparse_map.SampleFromMap(map);
  EXPECT_GE(sparse_map.NumNodes(), 5u);
}

TEST(DeformationGraph, BadInputIsRefusedClearly) {
  DeformationGraph graph;
  SurfelMap empty;
  EXPECT_THROW(graph.SampleFromMap(empty), std::invalid_argument);
  EXPECT_THROW(graph.Optimize({DeformationConstraint::Pin({0, 0, 0}, 0)}), std::invalid_argument);
  std::vector<Eigen::Vector3d> pos(6, Eigen::Vector3d::Zero());
  std::vector<int32_t> times{0, 1, 2, 3, 4, 5};
  EXPECT_THROW(graph.SetNodes(pos, {0, 1}), std::invalid_argument);
  pos[2].x() = std::nan("");
  EXPECT_THROW(graph.SetNodes(pos, times), std::invalid_argument);
  pos[2].x() = 1.0;
  pos[4] = {2, 0, 0};
  graph.SetNodes(pos, times);  // coincident nodes are allowed (equal weights)
  const NodeInfluence inf = graph.Influence({0, 0, 0}, 2);
  double sum = 0;
  for (int i = 0; i < inf.count; ++i) sum += inf.weight[i];
  EXPECT_NEAR(sum, 1.0, 1e-12);
  const Eigen::Vector3d nan_point(std::nan(""), 0, 0);
  EXPECT_THROW(graph.Optimize({DeformationConstraint::Point(nan_point, 1, {0, 0, 0})}),
               std::invalid_argument);
  EXPECT_THROW(graph.Influence(nan_point, 0), std::invalid_argument);
  const DeformationResult none = graph.Optimize({});
  EXPECT_FALSE(none.accepted);
  EXPECT_FALSE(none.reason.empty());
  EXPECT_FALSE(graph.deformed());
}

TEST(DeformationGraph, PinsAloneMoveNothing) {
  const DriftedStrip strip;
  SurfelMap map = strip.Map();
  const std::vector<Surfel> before = Snapshot(map);
  std::vector<DeformationConstraint> pins;
  for (size_t i = 0; i < strip.truth.size(); i += 97) {
    pins.push_back(DeformationConstraint::Pin(strip.drifted[i], strip.time[i]));
  }
  DeformationGraph graph(StripOptions());
  graph.SampleFromMap(map);
  // By default the acceptance test declines: nothing needs fixing.
  const DeformationResult declined = graph.Optimize(pins);
  EXPECT_FALSE(declined.accepted);
  EXPECT_NE(declined.reason.find("nothing to fix"), std::string::npos);
  EXPECT_EQ(declined.mean_error_before, 0.0);

  // Forced to optimise, the solution stays the identity.
  DeformationGraphOptions o = StripOptions();
  o.min_mean_error_before = 0.0;
  DeformationGraph forced(o);
  forced.SampleFromMap(map);
  const DeformationResult r = forced.Optimize(pins);
  ASSERT_TRUE(r.accepted) << r.reason;
  EXPECT_LT(r.cost_after, 1e-12);
  forced.DeformMap(map);
  const std::vector<Surfel> after = Snapshot(map);
  ASSERT_EQ(after.size(), before.size());
  double max_move = 0;
  for (size_t i = 0; i < after.size(); ++i) {
    max_move = std::max(max_move, (after[i].position - before[i].position).cast<double>().norm());
  }
  EXPECT_LT(max_move, 1e-5);
}

TEST(DeformationGraph, SyntheticLoopIsPulledBack) {
  const DriftedStrip strip;
  SurfelMap map = strip.Map();
  const MapError before = ErrorToTruth(map, strip);
  const auto constraints = strip.LoopConstraints();
  DeformationGraph graph(StripOptions());
  graph.SampleFromMap(map);
  ASSERT_EQ(graph.NumNodes(), 144u);
  const DeformationResult r = graph.Optimize(constraints);
  ASSERT_TRUE(r.accepted) << r.reason << " (mean after " << r.mean_error_after << " m, cost "
                          << r.cost_after << ")";
  EXPECT_TRUE(graph.deformed());
  EXPECT_GT(r.mean_error_before, 0.3);
  EXPECT_LT(r.mean_error_after, r.mean_error_before / 50);
  EXPECT_LT(r.cost_after, r.cost_before);
  graph.DeformMap(map);
  const MapError after = ErrorToTruth(map, strip);
  std::cout << "[loop] " << graph.NumNodes() << " nodes, " << constraints.size()
            << " constraints, " << r.iterations << " iterations, " << r.solve_seconds
            << " s; constraint error " << r.mean_error_before << " -> " << r.mean_error_after
            << " m; cost " << r.cost_before << " -> " << r.cost_after << "; map mean error "
            << before.mean << " -> " << after.mean << " m (drifted half " << before.mean_new
            << " -> " << after.mean_new << " m); old part max " << after.max_old
            << " m; max normal error " << before.max_normal_angle * 180 / M_PI << " -> "
            << after.max_normal_angle * 180 / M_PI << " deg, mean "
            << before.mean_normal_angle * 180 / M_PI << " -> "
            << after.mean_normal_angle * 180 / M_PI << " deg\n";
  EXPECT_EQ(map.size(), strip.truth.size());
  EXPECT_GT(before.mean, 0.08);
  EXPECT_LT(after.mean, before.mean / 5);
  EXPECT_LT(after.mean_new, before.mean_new / 5);
  EXPECT_LT(after.max_old, 0.005);
  EXPECT_LT(after.max_normal_dev, 1e-5);
  // Between the constrained ends the graph only interpolates: the normals stay within a couple
  // of degrees of the truth (a bend of the flat strip is cheap for E_reg), not exact.
  EXPECT_LT(after.max_normal_angle, 2.0 * M_PI / 180);

  // A camera that rode along the drifted end is brought back near its true pose, and stays SE3.
  const int c = DriftedStrip::kColumns - 5;
  const geometry::SE3 T_true(geometry::SO3::Exp({0.1, -0.2, 0.3}), Eigen::Vector3d(0.2 * c, 1, 2));
  const geometry::SE3 T_drift = DriftedStrip::Drift(c) * T_true;
  const geometry::SE3 T_fixed = graph.DeformPose(T_drift, c);
  const Eigen::Matrix3d R = T_fixed.RotationMatrix();
  EXPECT_LT((R.transpose() * R - Eigen::Matrix3d::Identity()).norm(), 1e-9);
  EXPECT_NEAR(R.determinant(), 1.0, 1e-9);
  const double err_before = (T_drift.Translation() - T_true.Translation()).norm();
  const double err_after = (T_fixed.Translation() - T_true.Translation()).norm();
  EXPECT_LT(err_after, err_before / 5);
  const double rot_before = geometry::SO3(T_drift.RotationMatrix() *
                                          T_true.RotationMatrix().transpose()).Log().norm();
  const double rot_after = geometry::SO3(R * T_true.RotationMatrix().transpose()).Log().norm();
  EXPECT_LT(rot_after, rot_before / 2);
  // Normal deformation of a single vertex stays unit.
  const Eigen::Vector3d n = graph.DeformNormal(Eigen::Vector3d::UnitZ(), strip.drifted.back(), c);
  EXPECT_NEAR(n.norm(), 1.0, 1e-12);
}

TEST(DeformationGraph, ContradictoryConstraintsAreRejected) {
  const DriftedStrip strip;
  SurfelMap map = strip.Map();
  const std::vector<Surfel> before = Snapshot(map);
  auto constraints = strip.LoopConstraints();
  // The same drifted points are also asked to go 3 m the other way.
  const size_t n = constraints.size();
  for (size_t i = 0; i < n; ++i) {
    if (constraints[i].type != Type::kPoint) continue;
    DeformationConstraint other = constraints[i];
    other.target += Eigen::Vector3d(0, -3, 0);
    constraints.push_back(other);
  }
  DeformationGraph graph(StripOptions());
  graph.SampleFromMap(map);
  const DeformationResult r = graph.Optimize(constraints);
  std::cout << "[contradictory] mean error " << r.mean_error_before << " -> " << r.mean_error_after
            << " m, cost " << r.cost_before << " -> " << r.cost_after << ": " << r.reason << "\n";
  EXPECT_FALSE(r.accepted);
  EXPECT_FALSE(r.reason.empty());
  EXPECT_FALSE(graph.deformed());
  graph.DeformMap(map);
  const std::vector<Surfel> after = Snapshot(map);
  ASSERT_EQ(after.size(), before.size());
  for (size_t i = 0; i < after.size(); ++i) {
    ASSERT_EQ(after[i].position, before[i].position);
    ASSERT_EQ(after[i].normal, before[i].normal);
  }
  EXPECT_EQ(graph.DeformPoint({1, 2, 3}, 200), Eigen::Vector3d(1, 2, 3));

  // With the mean-error test switched off, the total residual still rejects it.
  DeformationGraphOptions o = StripOptions();
  o.max_mean_error_after = 100.0;
  DeformationGraph by_cost(o);
  by_cost.SampleFromMap(map);
  const DeformationResult rc = by_cost.Optimize(constraints);
  EXPECT_FALSE(rc.accepted);
  EXPECT_NE(rc.reason.find("residual"), std::string::npos) << rc.reason;
  EXPECT_FALSE(by_cost.deformed());

  // A relative bound: the optimisation halves the error of this set (about 1.2 -> 0.6 m), so a
  // bound of a tenth of the error before still rejects it and one of 90 % accepts it.
  for (const double rel : {0.1, 0.9}) {
    DeformationGraphOptions ro = StripOptions();
    ro.max_relative_error_after = rel;
    ro.max_total_cost_after = 1e9;
    DeformationGraph g(ro);
    g.SampleFromMap(map);
    const DeformationResult rr = g.Optimize(constraints);
    EXPECT_EQ(rr.accepted, rel > 0.5) << rel << ": " << rr.reason;
    EXPECT_LT(rr.mean_error_after, 0.9 * rr.mean_error_before);
  }
}

TEST(DeformationGraph, RelativeConstraintsTieTwoDeformedEnds) {
  // An old patch (times 0..19) and a new patch 2 m beside it (times 290..309). Relative
  // constraints ask points of both to meet, pins hold the old patch, so the new one must move.
  std::vector<Eigen::Vector3d> pos;
  std::vector<int32_t> times;
  for (int i = 0; i < 20; ++i) {
    const Eigen::Vector3d p(i % 10, 0.5 * (i / 10) + 0.1 * (i % 3), 0.05 * (i % 4));
    pos.push_back(p);
    times.push_back(i);
    pos.push_back(p + Eigen::Vector3d(0, 2, 0));
    times.push_back(290 + i);
  }
  DeformationGraph graph;
  graph.SetNodes(pos, times);
  std::vector<DeformationConstraint> cs;
  std::vector<std::pair<Eigen::Vector3d, int32_t>> old_points;
  for (int i = 0; i < 20; i += 3) {
    const Eigen::Vector3d p(i % 10, 0.5 * (i / 10) + 0.2, 0.02);
    cs.push_back(DeformationConstraint::Relative(p + Eigen::Vector3d(0, 2, 0), 290 + i, p, i));
    cs.push_back(DeformationConstraint::Pin(p, i));
    old_points.emplace_back(p, i);
  }
  // Relative constraints do not count in the "nothing to fix" test; the pins have no error.
  const DeformationResult pins_only = graph.Optimize(cs);
  EXPECT_FALSE(pins_only.accepted);
  EXPECT_NE(pins_only.reason.find("nothing to fix"), std::string::npos);
  cs.push_back(DeformationConstraint::Point({9, 2.7, 0.02}, 299, {9, 0.7, 0.02}));
  DeformationGraphOptions o;
  o.min_mean_error_before = 0.0;
  DeformationGraph forced(o);
  forced.SetNodes(pos, times);
  const DeformationResult r = forced.Optimize(cs);
  ASSERT_TRUE(r.accepted) << r.reason;
  for (const DeformationConstraint& c : cs) {
    if (c.type != Type::kRelative) continue;
    const Eigen::Vector3d a = forced.DeformPoint(c.source, c.source_time);
    const Eigen::Vector3d b = forced.DeformPoint(c.target, c.target_time);
    EXPECT_GT((c.source - c.target).norm(), 1.9);
    EXPECT_LT((a - b).norm(), 0.05);
    EXPECT_LT((b - c.target).norm(), 0.05);  // the pinned end stays (pins and ties compromise)
  }
}

TEST(DeformationGraph, IsDeterministic) {
  const DriftedStrip strip;
  SurfelMap a = strip.Map(), b = strip.Map();
  DeformationGraph ga(StripOptions()), gb(StripOptions());
  ga.SampleFromMap(a);
  gb.SampleFromMap(b);
  const DeformationResult ra = ga.Optimize(strip.LoopConstraints());
  const DeformationResult rb = gb.Optimize(strip.LoopConstraints());
  ASSERT_TRUE(ra.accepted && rb.accepted);
  EXPECT_EQ(ra.cost_after, rb.cost_after);
  EXPECT_EQ(ra.iterations, rb.iterations);
  for (size_t j = 0; j < ga.NumNodes(); ++j) {
    EXPECT_EQ(ga.nodes()[j].R, gb.nodes()[j].R);
    EXPECT_EQ(ga.nodes()[j].t, gb.nodes()[j].t);
  }
  ga.DeformMap(a);
  gb.DeformMap(b);
  const auto sa = Snapshot(a), sb = Snapshot(b);
  ASSERT_EQ(sa.size(), sb.size());
  for (size_t i = 0; i < sa.size(); ++i) ASSERT_EQ(sa[i].position, sb[i].position);
}

}  // namespace
}  // namespace hsdslam::dense
