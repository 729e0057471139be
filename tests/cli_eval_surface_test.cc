// System tests of `hsdslam eval-surface`: the program as a user runs it, on PLY files.
#include <array>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "geometry/se3.h"
#include "io/ply.h"
#include "tests/cli.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

using testing::Quote;
using testing::ReadJson;
using testing::RunHsdslam;
using Result = testing::CliResult;

// Grid steps and offsets that floats hold exactly, so the distances are exact after the PLY.
io::PointCloud PlaneGrid(int n, float step, float z) {
  io::PointCloud cloud;
  for (int i = 0; i < n; ++i) {
    for (int j = 0; j < n; ++j) cloud.points.emplace_back(i * step, j * step, z);
  }
  return cloud;
}

TEST(CliEvalSurface, HelpHasAnExample) {
  const Result r = RunHsdslam("eval-surface --help");
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("Example"), std::string::npos) << r.output;
}

TEST(CliEvalSurface, PlaneOffsetThroughBinaryAndAsciiPly) {
  const auto dir = testing::TempDir("plane");
  io::WritePly(dir / "ref.ply", PlaneGrid(40, 0.03125f, 0.0f));
  {
    // The model as ASCII PLY, as other tools write it.
    std::ofstream out(dir / "est.ply");
    out << "ply\nformat ascii 1.0\nelement vertex " << 20 * 20
        << "\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    for (int i = 0; i < 20; ++i) {
      for (int j = 0; j < 20; ++j) out << i * 0.0625 << " " << j * 0.0625 << " 0.25\n";
    }
  }
  Result r = RunHsdslam("eval-surface --est " + Quote(dir / "est.ply") + " --ref " +
                        Quote(dir / "ref.ply") + " --voxel 0 --json " + Quote(dir / "s.json"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("accuracy [m]"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("of reference points have a model point within"), std::string::npos);
  nlohmann::json j = ReadJson(dir / "s.json");
  EXPECT_DOUBLE_EQ(j["accuracy"]["mean"].get<double>(), 0.25);
  EXPECT_DOUBLE_EQ(j["accuracy"]["median"].get<double>(), 0.25);
  EXPECT_DOUBLE_EQ(j["accuracy"]["rmse"].get<double>(), 0.25);
  EXPECT_GE(j["completeness"]["mean"].get<double>(), 0.25);
  EXPECT_DOUBLE_EQ(j["completeness"]["fraction"].get<double>(), 0.0);  // 0.25 > 0.1
  EXPECT_EQ(j["points"]["est"], 400);
  EXPECT_EQ(j["points"]["ref"], 1600);
  EXPECT_EQ(j["align"]["method"], "none");
  EXPECT_TRUE(j["completeness"]["definition"].is_string());

  // The model covers x, y in [0, 1.1875] of the reference's [0, 1.21875]: with a 0.3 m
  // threshold every reference point is within reach.
  r = RunHsdslam("eval-surface --est " + Quote(dir / "est.ply") + " --ref " +
                 Quote(dir / "ref.ply") + " --voxel 0 --threshold 0.3 --json " +
                 Quote(dir / "t.json"));
  ASSERT_EQ(r.code, 0) << r.output;
  j = ReadJson(dir / "t.json");
  EXPECT_DOUBLE_EQ(j["completeness"]["fraction"].get<double>(), 1.0);
  EXPECT_DOUBLE_EQ(j["completeness"]["threshold"].get<double>(), 0.3);
}

TEST(CliEvalSurface, IcpThroughTheProgram) {
  // Floor and two walls of a 2 m corner, 2 mm noise: all six degrees of freedom are observable.
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(0.0f, 2.0f);
  std::normal_distribution<float> noise(0.0f, 0.002f);
  io::PointCloud ref;
  for (int k = 0; k < 15000; ++k) {
    Eigen::Vector3f p(u(rng), u(rng), u(rng));
    p[k % 3] = 0.0137f;  // off the voxel faces, which would split every wall in two
    ref.points.push_back(p + Eigen::Vector3f(noise(rng), noise(rng), noise(rng)));
  }
  geometry::Vec6 xi;
  xi << 0.02, 0.01, -0.015, 0.01, 0.005, -0.008;
  const geometry::SE3 T_ref_est = geometry::SE3::Exp(xi);
  io::PointCloud est;
  for (const Eigen::Vector3f& p : ref.points) {
    est.points.push_back((T_ref_est.Inverse() * p.cast<double>()).cast<float>());
  }
  const auto dir = testing::TempDir("icp");
  io::WritePly(dir / "ref.ply", ref);
  io::WritePly(dir / "est.ply", est);
  const Result r = RunHsdslam("eval-surface --est " + Quote(dir / "est.ply") + " --ref " +
                              Quote(dir / "ref.ply") + " --voxel 0.05 --align icp --json " +
                              Quote(dir / "s.json"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("converged"), std::string::npos) << r.output;
  const nlohmann::json j = ReadJson(dir / "s.json");
  EXPECT_EQ(j["align"]["method"], "icp");
  EXPECT_GT(j["align"]["iterations"].get<int>(), 1);
  const nlohmann::json& q = j["align"]["quaternion_xyzw"];
  const nlohmann::json& t = j["align"]["translation"];
  const geometry::SE3 T_found(
      geometry::SO3(Eigen::Quaterniond(q[3].get<double>(), q[0].get<double>(),
                                       q[1].get<double>(), q[2].get<double>())),
      geometry::Vec3(t[0].get<double>(), t[1].get<double>(), t[2].get<double>()));
  const geometry::Vec6 err = (T_ref_est.Inverse() * T_found).Log();
  // Both clouds are downsampled on the same grid but in different frames, so their centroids
  // differ by up to a voxel: checked to a few millimetres here; the unit tests check 1 mm.
  EXPECT_LT(err.head<3>().norm(), 5e-3) << r.output;
  EXPECT_LT(err.tail<3>().norm() * 180.0 / M_PI, 0.2) << r.output;
  EXPECT_LT(j["accuracy"]["mean"].get<double>(), 0.02);
}

TEST(CliEvalSurface, BadInputIsOneErrorLineAndNonZeroExit) {
  const auto dir = testing::TempDir("bad");
  const std::string header = "ply\nformat ascii 1.0\nelement vertex ";
  const std::string props = "\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
  std::ofstream(dir / "empty.ply") << header << 0 << props;
  std::ofstream(dir / "nan.ply") << header << 2 << props << "0 0 0\n1 nan 0\n";
  std::ofstream(dir / "ok.ply") << header << 3 << props << "0 0 0\n1 0 0\n0 1 0\n";
  const std::string ok = Quote(dir / "ok.ply");

  Result r = RunHsdslam("eval-surface --est " + Quote(dir / "missing.ply") + " --ref " + ok);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("error: "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("missing.ply"), std::string::npos) << r.output;

  r = RunHsdslam("eval-surface --est " + ok + " --ref " + Quote(dir / "empty.ply"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("empty.ply"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("no points"), std::string::npos) << r.output;

  r = RunHsdslam("eval-surface --est " + Quote(dir / "nan.ply") + " --ref " + ok);
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("nan.ply"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("non-finite"), std::string::npos) << r.output;

  r = RunHsdslam("eval-surface --est " + ok + " --ref " + ok + " --align p2p");
  EXPECT_NE(r.code, 0);

  r = RunHsdslam("eval-surface --est " + ok + " --ref " + ok + " --align icp");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("error: ICP"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace hsdslam
