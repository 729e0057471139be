// System tests of `hsdslam run`, the hybrid system: the program as a user runs it, on a drive the
// program renders itself.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "tests/cli.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

using testing::Quote;
using testing::ReadJson;
using testing::RunHsdslam;

size_t CountLines(const std::filesystem::path& file) {
  std::ifstream in(file);
  size_t n = 0;
  for (std::string line; std::getline(in, line);) ++n;
  return n;
}

TEST(CliRun, HelpHasAnExample) {
  const testing::CliResult r = RunHsdslam("run --help");
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("Example"), std::string::npos) << r.output;
}

TEST(CliRun, WritesTheTrajectoryMapAndSummaryOfARenderedDrive) {
  const auto dir = testing::TempDir("run");
  const int frames = testing::kSanitizerBuild ? 10 : 30;
  testing::CliResult r = RunHsdslam("synth --preset short --frames " + std::to_string(frames) +
                                    " --size 320x96 --no-lidar --out " + Quote(dir / "seq"));
  ASSERT_EQ(r.code, 0) << r.output;
  r = RunHsdslam("run " + Quote(dir / "seq") + " --depth gt --out " + Quote(dir / "out"));
  ASSERT_EQ(r.code, 0) << r.output;
  for (const char* f :
       {"trajectory.tum", "trajectory.kitti", "sparse_trajectory.tum", "map.ply", "loops.csv",
        "frames.csv", "trajectory_online.tum", "summary.json", "render_final.png", "viewer.html"}) {
    EXPECT_TRUE(std::filesystem::exists(dir / "out" / f)) << f;
  }
  EXPECT_EQ(CountLines(dir / "out" / "trajectory.kitti"), static_cast<size_t>(frames));
  EXPECT_EQ(CountLines(dir / "out" / "frames.csv"), static_cast<size_t>(frames) + 1);
  EXPECT_EQ(CountLines(dir / "out" / "loops.csv"), 1u);  // the header: no revisit
  const nlohmann::json s = ReadJson(dir / "out" / "summary.json");
  EXPECT_EQ(s["frames"].get<int>(), frames);
  EXPECT_EQ(s["depth_source"].get<std::string>(), "gt");
  EXPECT_DOUBLE_EQ(s["depth_weight"].get<double>(), 10.0);
  EXPECT_GT(s["stable_surfels"].get<int>(), 0);
  ASSERT_TRUE(s.contains("ate_se3_rmse_m")) << s.dump();
  EXPECT_LT(s["ate_se3_rmse_m"].get<double>(), 0.2);
  EXPECT_GT(s["pose_source"].value("dense", 0), frames / 2);
  EXPECT_EQ(s["mode"].get<std::string>(), "H+L");
  EXPECT_GT(s["pose_reason"].value("refined", 0), frames / 2);

  // Mode O fuses at the sparse poses and says so; mode sparse writes an empty map.
  r = RunHsdslam("run " + Quote(dir / "seq") +
                 " --depth gt --mode O --no-render --no-viewer --out " + Quote(dir / "o"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_FALSE(std::filesystem::exists(dir / "o" / "viewer.html"));
  // `hsdslam view` writes it afterwards; a missing folder is an error.
  r = RunHsdslam("view " + Quote(dir / "o") + " --out " + Quote(dir / "o.html"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_GT(std::filesystem::file_size(dir / "o.html"), 500'000u);  // three.js alone is ~690 KB
  EXPECT_NE(RunHsdslam("view " + Quote(dir / "missing")).code, 0);
  const nlohmann::json o = ReadJson(dir / "o" / "summary.json");
  EXPECT_EQ(o["mode"].get<std::string>(), "O");
  EXPECT_EQ(o["pose_source"].value("dense", 0), 0);
  EXPECT_GT(o["pose_reason"].value("mode-O", 0), frames / 2);
  r = RunHsdslam("run " + Quote(dir / "seq") + " --depth gt --mode sparse --no-render --out " +
                 Quote(dir / "s"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(ReadJson(dir / "s" / "summary.json")["surfels"].get<int>(), 0);
}

// TUM freiburg1 has lens distortion: `run` and `dense` undistort colour and depth for the dense
// side (before, DenseSlam refused the camera).
TEST(CliRun, UndistortsTumFreiburg1ForTheDenseSide) {
  const auto seq = testing::SharedData("tum-rgbd/rgbd_dataset_freiburg1_xyz_first37");
  HSDSLAM_REQUIRE_DATA(seq);
  const auto dir = testing::TempDir("tum");
  for (const char* cmd : {"run", "dense"}) {
    const auto out = dir / cmd;
    const testing::CliResult r = RunHsdslam(std::string(cmd) + " " + Quote(seq) +
                                            " --depth sensor --frames 20 --no-render --out " +
                                            Quote(out));
    ASSERT_EQ(r.code, 0) << r.output;
    const nlohmann::json s = ReadJson(out / "summary.json");
    EXPECT_EQ(s["frames_processed"].get<int>(), 20) << cmd;
    ASSERT_TRUE(s.contains("ate_se3_rmse_m")) << s.dump();
    EXPECT_LT(s["ate_se3_rmse_m"].get<double>(), 0.03) << cmd;  // a handheld desk, centimetres
    EXPECT_GT(s["stable_surfels"].get<int>(), 1000) << cmd;
  }
}

TEST(CliRun, BadInputIsOneErrorLineAndNonZeroExit) {
  const auto dir = testing::TempDir("bad");
  testing::CliResult r =
      RunHsdslam("run " + Quote(dir / "missing") + " --depth gt --out " + Quote(dir / "out"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("error:"), std::string::npos) << r.output;
  r = RunHsdslam("run " + Quote(dir) + " --depth gt --out " + Quote(dir / "out") +
                 " --depth-weight -1");
  EXPECT_NE(r.code, 0) << r.output;
  r = RunHsdslam("run " + Quote(dir) + " --depth gt --out " + Quote(dir / "out") + " --mode both");
  EXPECT_NE(r.code, 0) << r.output;
}

}  // namespace
}  // namespace hsdslam
