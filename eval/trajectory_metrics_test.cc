#include "eval/trajectory_metrics.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <random>

#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::eval {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;
using geometry::Vec6;

// A curvy drive: yaw and pitch oscillate, the camera moves forward (z) by `step` metres a frame.
io::Trajectory CurvyDrive(size_t n, double step, double rate_hz = 10.0) {
  io::Trajectory traj;
  SE3 T;
  for (size_t i = 0; i < n; ++i) {
    traj.stamps.push_back(static_cast<double>(i) / rate_hz);
    traj.poses.push_back(T);
    const double yaw = 0.02 * std::sin(0.05 * static_cast<double>(i));
    const double pitch = 0.002 * std::cos(0.03 * static_cast<double>(i));
    T = T * SE3(SO3::Exp(Vec3(pitch, yaw, 0.0)), Vec3(0.0, 0.0, step));
  }
  return traj;
}

io::Trajectory Transformed(const io::Trajectory& in, const SE3& T_new_old, double scale) {
  io::Trajectory out = in;
  for (SE3& P : out.poses) {
    const SE3 moved = T_new_old * P;
    P = SE3(moved.Rotation(), scale * moved.Translation());
  }
  return out;
}

TEST(TrajectoryEvalOptions, CheckRejectsBadValues) {
  TrajectoryEvalOptions o;
  EXPECT_NO_THROW(o.Check());
  o.max_dt = -1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.rpe_delta = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.kitti_step = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.kitti_lengths_m = {100, -5};
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.max_dt = std::nan("");
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

TEST(TrajectoryMetrics, ParsesNames) {
  EXPECT_EQ(ParseAlignment("sim3"), Alignment::kSim3);
  EXPECT_EQ(ParseAlignment("se3"), Alignment::kSE3);
  EXPECT_EQ(ParseAlignment("none"), Alignment::kNone);
  EXPECT_THROW(ParseAlignment("affine"), std::invalid_argument);
  EXPECT_EQ(ParseFileFormat("tum"), FileFormat::kTum);
  EXPECT_THROW(ParseFileFormat("euroc"), std::invalid_argument);
}

TEST(TrajectoryMetrics, StatsFollowNumpy) {
  const ErrorStats odd = ComputeStats({3.0, 1.0, 2.0});
  EXPECT_DOUBLE_EQ(odd.median, 2.0);
  EXPECT_DOUBLE_EQ(odd.mean, 2.0);
  EXPECT_DOUBLE_EQ(odd.max, 3.0);
  EXPECT_DOUBLE_EQ(odd.rmse, std::sqrt(14.0 / 3.0));
  const ErrorStats even = ComputeStats({4.0, 1.0, 2.0, 3.0});
  EXPECT_DOUBLE_EQ(even.median, 2.5);
  EXPECT_THROW(ComputeStats({}), std::invalid_argument);
}

TEST(TrajectoryMetrics, IdenticalTrajectoriesGiveZeroError) {
  const io::Trajectory gt = CurvyDrive(1500, 1.0);
  TrajectoryEvalOptions o;
  o.association = Association::kByIndex;
  for (Alignment a : {Alignment::kNone, Alignment::kSE3, Alignment::kSim3}) {
    o.alignment = a;
    const TrajectoryEvaluation ev = EvaluateTrajectory(gt, gt, o);
    EXPECT_EQ(ev.pairs, 1500u);
    EXPECT_NEAR(ev.ate.stats.rmse, 0.0, 1e-6);
    EXPECT_NEAR(ev.ate.stats.max, 0.0, 1e-6);
    EXPECT_NEAR(ev.rpe.trans_m.rmse, 0.0, 1e-9);
    EXPECT_NEAR(ev.rpe.rot_deg.rmse, 0.0, 1e-4);
    ASSERT_TRUE(ev.kitti.t_rel_percent.has_value());
    EXPECT_NEAR(*ev.kitti.t_rel_percent, 0.0, 1e-6);
    EXPECT_NEAR(*ev.kitti.r_rel_deg_per_100m, 0.0, 1e-4);
    EXPECT_EQ(ev.kitti.per_length.size(), 8u);
    EXPECT_NEAR(ev.ate.T_gt_est.Scale(), 1.0, 1e-9);
  }
}

TEST(TrajectoryMetrics, Se3AlignmentRemovesRigidOffset) {
  const io::Trajectory gt = CurvyDrive(300, 0.5);
  Vec6 xi;
  xi << 5.0, -2.0, 10.0, 0.3, -0.2, 0.9;
  const SE3 T_est_gt = SE3::Exp(xi);
  const io::Trajectory est = Transformed(gt, T_est_gt, 1.0);
  TrajectoryEvalOptions o;
  o.association = Association::kByIndex;
  o.alignment = Alignment::kNone;
  EXPECT_GT(EvaluateTrajectory(gt, est, o).ate.stats.rmse, 1.0);
  o.alignment = Alignment::kSE3;
  const TrajectoryEvaluation ev = EvaluateTrajectory(gt, est, o);
  EXPECT_NEAR(ev.ate.stats.rmse, 0.0, 1e-6);
  // The recovered alignment is the inverse of the applied offset.
  const SE3 recovered = ev.ate.T_gt_est.ToSE3() * T_est_gt;
  EXPECT_NEAR(recovered.Log().norm(), 0.0, 1e-6);
  // Relative metrics never depend on a rigid change of world frame.
  EXPECT_NEAR(ev.rpe.trans_m.rmse, 0.0, 1e-9);
  EXPECT_NEAR(*ev.kitti.t_rel_percent, 0.0, 1e-6);
}

TEST(TrajectoryMetrics, Sim3AlignmentRemovesKnownScale) {
  const io::Trajectory gt = CurvyDrive(300, 0.5);
  Vec6 xi;
  xi << 1.0, 2.0, 3.0, -0.1, 0.4, 0.2;
  const io::Trajectory est = Transformed(gt, SE3::Exp(xi), 0.25);
  TrajectoryEvalOptions o;
  o.association = Association::kByIndex;
  o.alignment = Alignment::kSE3;
  const TrajectoryEvaluation rigid = EvaluateTrajectory(gt, est, o);
  EXPECT_GT(rigid.ate.stats.rmse, 1.0);
  EXPECT_GT(rigid.rpe.trans_m.rmse, 0.3);
  o.alignment = Alignment::kSim3;
  const TrajectoryEvaluation ev = EvaluateTrajectory(gt, est, o);
  EXPECT_NEAR(ev.ate.T_gt_est.Scale(), 4.0, 1e-9);
  EXPECT_NEAR(ev.ate.stats.rmse, 0.0, 1e-6);
  // With Sim3 the relative metrics see the rescaled estimate.
  EXPECT_NEAR(ev.rpe.trans_m.rmse, 0.0, 1e-9);
}

TEST(TrajectoryMetrics, KnownRpeOfAConstantStepError) {
  // Straight drive, 1 m a frame; the estimate moves 1.1 m a frame and yaws 0.5 deg too much.
  io::Trajectory gt, est;
  const double extra_yaw = 0.5 * M_PI / 180.0;
  SE3 P;
  for (int i = 0; i < 50; ++i) {
    gt.stamps.push_back(i);
    est.stamps.push_back(i);
    gt.poses.emplace_back(SO3(), Vec3(0, 0, i));
    est.poses.push_back(P);
    P = P * SE3(SO3::Exp(Vec3(0, extra_yaw, 0)), Vec3(0, 0, 1.1));
  }
  const AssociatedPoses pairs = AssociateByIndex(gt, est);
  const RpeResult rpe = ComputeRpe(pairs, 1);
  EXPECT_EQ(rpe.trans_m.count, 49u);
  EXPECT_NEAR(rpe.trans_m.rmse, 0.1, 1e-12);
  EXPECT_NEAR(rpe.rot_deg.rmse, 0.5, 1e-6);
  const RpeResult rpe2 = ComputeRpe(pairs, 2);
  EXPECT_EQ(rpe2.trans_m.count, 48u);
  EXPECT_THROW(ComputeRpe(pairs, 50), std::invalid_argument);
}

TEST(TrajectoryMetrics, StraightKilometreWithOnePercentScaleErrorGivesOnePercent) {
  // 0.25 m a frame (exact in binary) over 1000 m; the estimate travels 1% farther.
  constexpr double kStep = 0.25;
  io::Trajectory gt, est;
  for (int i = 0; i <= 4000; ++i) {
    gt.stamps.push_back(0.1 * i);
    est.stamps.push_back(0.1 * i);
    gt.poses.emplace_back(SO3(), Vec3(0, 0, kStep * i));
    est.poses.emplace_back(SO3(), Vec3(0, 0, 1.01 * kStep * i));
  }
  const KittiResult k =
      ComputeKittiRelative(AssociateByIndex(gt, est), 10, {100, 200, 300, 400, 500, 600, 700, 800});
  ASSERT_TRUE(k.t_rel_percent.has_value());
  // The devkit's last frame is the first one strictly beyond start + L, so each segment is
  // L + one step long while the error is divided by L.
  double sum = 0.0;
  size_t pairs = 0;
  for (int L = 100; L <= 800; L += 100) {
    const int frames = static_cast<int>(L / kStep) + 1;
    const size_t starts = static_cast<size_t>((4000 - frames) / 10 + 1);
    sum += starts * 1.0 * (L + kStep) / L;
    pairs += starts;
  }
  EXPECT_EQ(k.pairs, pairs);
  EXPECT_NEAR(*k.t_rel_percent, sum / pairs, 1e-9);
  EXPECT_NEAR(*k.t_rel_percent, 1.0, 2e-3);
  EXPECT_NEAR(*k.r_rel_deg_per_100m, 0.0, 1e-9);
  ASSERT_EQ(k.per_length.size(), 8u);
  EXPECT_NEAR(k.per_length[0].t_rel_percent, 1.0 * 100.25 / 100.0, 1e-9);
  EXPECT_EQ(k.per_length[7].pairs, static_cast<size_t>((4000 - 3201) / 10 + 1));
}

TEST(TrajectoryMetrics, ShortTrajectoryHasNoKittiPairsAndSaysWhy) {
  const io::Trajectory gt = CurvyDrive(100, 0.9);  // 89 m
  TrajectoryEvalOptions o;
  o.association = Association::kByIndex;
  const TrajectoryEvaluation ev = EvaluateTrajectory(gt, gt, o);
  EXPECT_EQ(ev.kitti.pairs, 0u);
  EXPECT_FALSE(ev.kitti.t_rel_percent.has_value());
  EXPECT_TRUE(ev.kitti.per_length.empty());
  EXPECT_NE(ev.kitti.note.find("100 m"), std::string::npos) << ev.kitti.note;
  const nlohmann::json j = ToJson(ev);
  EXPECT_TRUE(j["kitti"]["t_rel"].is_null());
  EXPECT_TRUE(j["kitti"].contains("note"));
  EXPECT_NE(FormatTable(ev).find("no KITTI t_rel"), std::string::npos);
}

TEST(TrajectoryMetrics, AssociatesByNearestTimestampWithinBound) {
  io::Trajectory gt, est;
  for (int i = 0; i < 100; ++i) {
    gt.stamps.push_back(0.1 * i);
    gt.poses.emplace_back(SO3(), Vec3(i, 0, 0));
  }
  // Estimate stamps: 4 ms late (kept), one 50 ms off (dropped), one before the ground truth.
  for (int i = 0; i < 20; ++i) {
    est.stamps.push_back(0.1 * (2 * i) + (i == 7 ? 0.05 : 0.004));
    est.poses.emplace_back(SO3(), Vec3(2 * i, 0, 0));
  }
  est.stamps.insert(est.stamps.begin(), -1.0);
  est.poses.insert(est.poses.begin(), SE3());
  const AssociatedPoses a = AssociateByTimestamp(gt, est, 0.01);
  ASSERT_EQ(a.size(), 19u);
  for (size_t k = 0; k < a.size(); ++k) {
    EXPECT_EQ(a.gt_index[k], 2 * (a.est_index[k] - 1));
    EXPECT_NE(a.est_index[k], 8u);
  }
  EXPECT_EQ(AssociateByTimestamp(gt, est, 0.001).size(), 0u);
  EXPECT_EQ(AssociateByTimestamp(gt, est, 0.06).size(), 20u);
  // The same pairs come out whichever trajectory is the longer one.
  const AssociatedPoses swapped = AssociateByTimestamp(est, gt, 0.01);
  EXPECT_EQ(swapped.size(), 19u);
}

TEST(TrajectoryMetrics, BadInputGivesClearErrors) {
  const io::Trajectory a = CurvyDrive(50, 1.0);
  const io::Trajectory b = CurvyDrive(49, 1.0);
  try {
    AssociateByIndex(a, b);
    FAIL() << "mismatched lengths accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("50"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("49"), std::string::npos);
  }
  // No stamp within the bound: an error, not metrics of nothing.
  io::Trajectory late = a;
  for (double& t : late.stamps) t += 1000.0;
  TrajectoryEvalOptions o;
  try {
    EvaluateTrajectory(a, late, o);
    FAIL() << "empty association accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("only 0 of 50"), std::string::npos) << e.what();
  }
  EXPECT_THROW(EvaluateTrajectory(io::Trajectory{}, a, o), std::invalid_argument);

  const auto dir = testing::TempDir("bad");
  const auto missing = dir / "missing.txt";
  try {
    ReadTrajectoryFiles(missing, missing, FileFormat::kAuto);
    FAIL() << "missing file accepted";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("missing.txt"), std::string::npos);
  }
  const auto garbage = dir / "garbage.txt";
  std::ofstream(garbage) << "1 2 3\n";
  EXPECT_THROW(ReadTrajectoryFiles(garbage, garbage, FileFormat::kAuto), io::IoError);
  const auto nan_file = dir / "nan.txt";
  std::ofstream(nan_file) << "0 0 0 0 0 0 0 nan\n";
  EXPECT_THROW(ReadTrajectoryFiles(nan_file, nan_file, FileFormat::kTum), io::IoError);
}

TEST(TrajectoryMetrics, FilesAndFormatsChooseTheAssociation) {
  const auto dir = testing::TempDir("files");
  const io::Trajectory gt = CurvyDrive(40, 1.0);
  io::WriteKittiTrajectory(dir / "gt.txt", gt);
  io::WriteTumTrajectory(dir / "est.tum", gt);
  TrajectoryFiles f = ReadTrajectoryFiles(dir / "gt.txt", dir / "gt.txt", FileFormat::kAuto);
  EXPECT_EQ(f.association, Association::kByIndex);
  EXPECT_TRUE(f.note.empty());
  f = ReadTrajectoryFiles(dir / "est.tum", dir / "est.tum", FileFormat::kAuto);
  EXPECT_EQ(f.association, Association::kByTimestamp);
  f = ReadTrajectoryFiles(dir / "gt.txt", dir / "est.tum", FileFormat::kAuto);
  EXPECT_EQ(f.association, Association::kByTimestamp);
  EXPECT_FALSE(f.note.empty());
  TrajectoryEvalOptions o;
  o.association = f.association;
  EXPECT_NEAR(EvaluateTrajectory(f.gt, f.est, o).ate.stats.rmse, 0.0, 1e-6);
  EXPECT_THROW(ReadTrajectoryFiles(dir / "gt.txt", dir / "gt.txt", FileFormat::kTum), io::IoError);
}

TEST(TrajectoryMetrics, JsonHasTheDocumentedPaths) {
  const io::Trajectory gt = CurvyDrive(1200, 1.0);
  Vec6 xi;
  xi << 0.0, 0.0, 0.0, 0.0, 0.01, 0.0;
  const io::Trajectory est = Transformed(gt, SE3::Exp(xi), 1.02);
  TrajectoryEvalOptions o;
  o.association = Association::kByIndex;
  o.alignment = Alignment::kSim3;
  const nlohmann::json j = ToJson(EvaluateTrajectory(gt, est, o));
  for (const char* path :
       {"/ate/rmse", "/ate/mean", "/ate/median", "/ate/max", "/rpe/trans_rmse", "/rpe/rot_rmse_deg",
        "/kitti/t_rel", "/kitti/r_rel", "/kitti/per_length", "/align/scale", "/pairs"}) {
    EXPECT_TRUE(j.contains(nlohmann::json::json_pointer(path))) << path;
  }
  EXPECT_EQ(j["pairs"], 1200);
  EXPECT_NEAR(j["align"]["scale"].get<double>(), 1.0 / 1.02, 1e-9);
  ASSERT_TRUE(j["kitti"]["per_length"].is_array());
  ASSERT_EQ(j["kitti"]["per_length"].size(), 8u);
  EXPECT_EQ(j["kitti"]["per_length"][0]["length_m"], 100.0);
  EXPECT_GT(j["kitti"]["per_length"][0]["pairs"].get<int>(), 0);
}

// Reference values computed by an independent implementation (recorded with the data sets, in
// ../shared/docs/REFERENCE-METRICS.md, outside this repository), to 4 digits.
void ExpectSig4(double actual, double expected, const char* what) {
  EXPECT_NEAR(actual, expected, 5e-4 * std::abs(expected)) << what;
}

TEST(TrajectoryMetricsGolden, Kitti00OrbSlam) {
  const auto dir = testing::SharedData("reference-trajectories/evo");
  HSDSLAM_REQUIRE_DATA(dir / "KITTI_00_ORB.txt");
  const TrajectoryFiles f =
      ReadTrajectoryFiles(dir / "KITTI_00_gt.txt", dir / "KITTI_00_ORB.txt", FileFormat::kAuto);
  ASSERT_EQ(f.association, Association::kByIndex);
  TrajectoryEvalOptions o;
  o.association = f.association;
  o.alignment = Alignment::kSE3;
  const TrajectoryEvaluation ev = EvaluateTrajectory(f.gt, f.est, o);
  EXPECT_EQ(ev.pairs, 4541u);
  ASSERT_TRUE(ev.kitti.t_rel_percent.has_value());
  ExpectSig4(*ev.kitti.t_rel_percent, 0.6997, "t_rel");
  ExpectSig4(*ev.kitti.r_rel_deg_per_100m, 0.2533, "r_rel");
  EXPECT_EQ(ev.kitti.pairs, 3283u);
  const double t_ref[] = {1.0090, 0.8744, 0.7809, 0.7189, 0.6553, 0.5720, 0.4926, 0.4159};
  const double r_ref[] = {0.6141, 0.3526, 0.2528, 0.2072, 0.1712, 0.1486, 0.1205, 0.1000};
  ASSERT_EQ(ev.kitti.per_length.size(), 8u);
  for (size_t i = 0; i < 8; ++i) {
    EXPECT_EQ(ev.kitti.per_length[i].length_m, 100.0 * (i + 1));
    ExpectSig4(ev.kitti.per_length[i].t_rel_percent, t_ref[i], "per-length t_rel");
    ExpectSig4(ev.kitti.per_length[i].r_rel_deg_per_100m, r_ref[i], "per-length r_rel");
  }
  ExpectSig4(ev.ate.stats.rmse, 1.3034, "ATE rmse");
  ExpectSig4(ev.ate.stats.mean, 1.1570, "ATE mean");
  ExpectSig4(ev.ate.stats.median, 1.0656, "ATE median");
  ExpectSig4(ev.ate.stats.max, 3.5879, "ATE max");
  ExpectSig4(ev.rpe.trans_m.rmse, 0.02812, "RPE trans");
  ExpectSig4(ev.rpe.rot_deg.rmse, 0.1150, "RPE rot");

  const AteResult sim3 = ComputeAte(AssociateByIndex(f.gt, f.est), Alignment::kSim3);
  ExpectSig4(sim3.stats.rmse, 0.9377, "ATE Sim3 rmse");
  EXPECT_NEAR(sim3.T_gt_est.Scale(), 1.004698, 5e-7);
}

TEST(TrajectoryMetricsGolden, TumFreiburg1XyzRgbdSlam) {
  const auto dir = testing::SharedData("reference-trajectories/evo");
  HSDSLAM_REQUIRE_DATA(dir / "freiburg1_xyz-rgbdslam.txt");
  const TrajectoryFiles f = ReadTrajectoryFiles(
      dir / "freiburg1_xyz-groundtruth.txt", dir / "freiburg1_xyz-rgbdslam.txt", FileFormat::kAuto);
  ASSERT_EQ(f.association, Association::kByTimestamp);
  TrajectoryEvalOptions o;
  o.association = f.association;
  const TrajectoryEvaluation ev = EvaluateTrajectory(f.gt, f.est, o);
  EXPECT_EQ(ev.est_poses, 788u);
  EXPECT_EQ(ev.gt_poses, 3000u);
  EXPECT_EQ(ev.pairs, 785u);
  ExpectSig4(ev.ate.stats.rmse, 0.01347, "ATE rmse");
  ExpectSig4(ev.ate.stats.mean, 0.01202, "ATE mean");
  ExpectSig4(ev.ate.stats.median, 0.01118, "ATE median");
  ExpectSig4(ev.ate.stats.max, 0.03476, "ATE max");
  ExpectSig4(ev.rpe.trans_m.rmse, 0.005764, "RPE trans");
  ExpectSig4(ev.rpe.rot_deg.rmse, 0.3536, "RPE rot");
  // fr1/xyz moves a few metres: the devkit's 100 m subsequences do not exist.
  EXPECT_FALSE(ev.kitti.t_rel_percent.has_value());
}

}  // namespace
}  // namespace hsdslam::eval
