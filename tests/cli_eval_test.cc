// System tests of `hsdslam eval` and `hsdslam eval-depth`: the program as a user runs it.
#include <array>
#include <cstdio>
#include <fstream>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/cli.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

using testing::Quote;
using testing::ReadJson;
using testing::RunHsdslam;
using Result = testing::CliResult;

TEST(CliEval, HelpHasAnExample) {
  for (const char* sub : {"eval", "eval-depth"}) {
    const Result r = RunHsdslam(std::string(sub) + " --help");
    EXPECT_EQ(r.code, 0) << r.output;
    EXPECT_NE(r.output.find("Example"), std::string::npos) << r.output;
  }
}

TEST(CliEval, KittiReferenceValuesThroughTheProgram) {
  const auto dir = testing::SharedData("reference-trajectories/evo");
  HSDSLAM_REQUIRE_DATA(dir / "KITTI_00_ORB.txt");
  const auto out = testing::TempDir("kitti");
  const Result r =
      RunHsdslam("eval --gt " + Quote(dir / "KITTI_00_gt.txt") + " --est " +
                 Quote(dir / "KITTI_00_ORB.txt") + " --json " + Quote(out / "m.json") +
                 " --plot " + Quote(out / "m.png"));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("t_rel"), std::string::npos);
  const nlohmann::json j = ReadJson(out / "m.json");
  EXPECT_NEAR(j["kitti"]["t_rel"].get<double>(), 0.6997, 5e-4 * 0.6997);
  EXPECT_NEAR(j["kitti"]["r_rel"].get<double>(), 0.2533, 5e-4 * 0.2533);
  EXPECT_NEAR(j["ate"]["rmse"].get<double>(), 1.3034, 5e-4 * 1.3034);
  EXPECT_NEAR(j["rpe"]["trans_rmse"].get<double>(), 0.02812, 5e-4 * 0.02812);
  EXPECT_EQ(j["pairs"], 4541);
  EXPECT_EQ(j["kitti"]["per_length"].size(), 8u);
  EXPECT_GT(std::filesystem::file_size(out / "m.png"), 10000u);

  const Result sim3 = RunHsdslam("eval --align sim3 --gt " + Quote(dir / "KITTI_00_gt.txt") +
                                 " --est " + Quote(dir / "KITTI_00_ORB.txt") + " --json " +
                                 Quote(out / "s.json"));
  ASSERT_EQ(sim3.code, 0) << sim3.output;
  EXPECT_NEAR(ReadJson(out / "s.json")["align"]["scale"].get<double>(), 1.004698, 5e-7);
}

TEST(CliEval, TumReferenceValuesThroughTheProgram) {
  const auto dir = testing::SharedData("reference-trajectories/evo");
  HSDSLAM_REQUIRE_DATA(dir / "freiburg1_xyz-rgbdslam.txt");
  const auto out = testing::TempDir("tum");
  const Result r = RunHsdslam("eval --gt " + Quote(dir / "freiburg1_xyz-groundtruth.txt") +
                              " --est " + Quote(dir / "freiburg1_xyz-rgbdslam.txt") +
                              " --json " + Quote(out / "m.json"));
  ASSERT_EQ(r.code, 0) << r.output;
  // The drive is far shorter than 100 m: said so, and null in the JSON.
  EXPECT_NE(r.output.find("no KITTI t_rel"), std::string::npos) << r.output;
  const nlohmann::json j = ReadJson(out / "m.json");
  EXPECT_EQ(j["pairs"], 785);
  EXPECT_NEAR(j["ate"]["rmse"].get<double>(), 0.01347, 5e-4 * 0.01347);
  EXPECT_NEAR(j["rpe"]["rot_rmse_deg"].get<double>(), 0.3536, 5e-4 * 0.3536);
  EXPECT_TRUE(j["kitti"]["t_rel"].is_null());
}

TEST(CliEval, BadInputIsOneErrorLineAndNonZeroExit) {
  const auto dir = testing::TempDir("bad");
  {
    std::ofstream(dir / "a.txt") << "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n";
    std::ofstream(dir / "b.txt") << "1 0 0 0 0 1 0 0 0 0 1 0\n";
    std::ofstream(dir / "nan.txt") << "1 0 0 0 0 1 0 0 0 0 1 nan\n";
  }
  Result r = RunHsdslam("eval --gt " + Quote(dir / "missing.txt") + " --est " +
                        Quote(dir / "a.txt"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("error: "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("missing.txt"), std::string::npos) << r.output;
  r = RunHsdslam("eval --gt " + Quote(dir / "a.txt") + " --est " + Quote(dir / "b.txt"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("equal lengths"), std::string::npos) << r.output;
  r = RunHsdslam("eval --gt " + Quote(dir / "a.txt") + " --est " + Quote(dir / "nan.txt"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("nan.txt:1"), std::string::npos) << r.output;
  r = RunHsdslam("eval-depth --pred " + Quote(dir / "nope") + " --gt " + Quote(dir));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("nope"), std::string::npos) << r.output;
}

TEST(CliEvalDepth, KittiGroundTruthAgainstItself) {
  const auto gt = testing::SharedData(
      "kitti-raw/train/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_02");
  HSDSLAM_REQUIRE_DATA(gt);
  const auto out = testing::TempDir("depth");
  const Result r = RunHsdslam("eval-depth --pred " + Quote(gt) + " --gt " + Quote(gt) +
                              " --garg-crop --median-scaling --json " + Quote(out / "d.json"));
  ASSERT_EQ(r.code, 0) << r.output;
  const nlohmann::json j = ReadJson(out / "d.json");
  EXPECT_EQ(j["images"], 5);
  EXPECT_DOUBLE_EQ(j["abs_rel"].get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(j["a1"].get<double>(), 1.0);
  ASSERT_EQ(j["scale_ratios"].size(), 5u);
  EXPECT_DOUBLE_EQ(j["scale_ratios"][0].get<double>(), 1.0);
}

}  // namespace
}  // namespace hsdslam
