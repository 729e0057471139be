// The shipped depth network (models/town-depth-96x320.onnx, trained by `hsdslam train-depth` on
// rendered drives, docs/TRAINING.md) on a render of a seed it was not trained on: its own metric
// output, no flags beyond --model (the model's metadata gives input size, normalisation and kind),
// scored by `hsdslam eval-depth` against the exact rendered depth.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <nlohmann/json.hpp>
#include <string>

#include "tests/cli.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

namespace fs = std::filesystem;
using testing::Quote;
using testing::RunHsdslam;

TEST(TownNetwork, MetricDepthOnAnUnseenRender) {
  const fs::path model = fs::path(HSDSLAM_SOURCE_DIR) / "models" / "town-depth-96x320.onnx";
  ASSERT_TRUE(fs::exists(model)) << model << " is part of the repository";
  const fs::path d = testing::TempDir("town_network");
  // Seed 5 and the street preset: the training renders were seeds 11-71 (docs/TRAINING.md).
  testing::CliResult r = RunHsdslam("synth --preset street --seed 5 --frames 12 --size 620x188 "
                                    "--no-lidar --no-shadows --out " + Quote(d / "seq"));
  ASSERT_EQ(r.code, 0) << r.output;
  r = RunHsdslam("depth " + Quote(d / "seq") + " --depth network --model " + Quote(model) +
                 " --no-preview --out " + Quote(d / "pred"));
  ASSERT_EQ(r.code, 0) << r.output;
  r = RunHsdslam("eval-depth --pred " + Quote(d / "pred") + " --gt " +
                 Quote(d / "seq" / "sequences" / "00" / "depth") + " --cap 80 --json " +
                 Quote(d / "eval.json"));
  ASSERT_EQ(r.code, 0) << r.output;
  const nlohmann::json m = testing::ReadJson(d / "eval.json");
  EXPECT_EQ(m["images"], 12);
  // Looser than docs/BENCHMARKS.md's figures over whole drives: 12 frames of one street.
  EXPECT_LT(m["abs_rel"].get<double>(), 0.15) << m.dump();
  EXPECT_GT(m["a1"].get<double>(), 0.85) << m.dump();
}

// A metric network's --scale ground takes the median of 20 frames' plane fits unless
// --scale-window says otherwise (apps/hsdslam/depth_cli.cc).
TEST(TownNetwork, GroundScaleOfAMetricNetworkDefaultsToATwentyFrameWindow) {
  const fs::path model = fs::path(HSDSLAM_SOURCE_DIR) / "models" / "town-depth-96x320.onnx";
  const fs::path d = testing::TempDir("town_network_window");
  testing::CliResult r = RunHsdslam("synth --preset street --seed 5 --frames 8 --size 620x188 "
                                    "--no-lidar --no-shadows --out " + Quote(d / "seq"));
  ASSERT_EQ(r.code, 0) << r.output;
  auto depth = [&](const std::string& name, const std::string& args) {
    const testing::CliResult run =
        RunHsdslam("depth " + Quote(d / "seq") + " --depth network --model " + Quote(model) +
                   " --scale ground " + args + " --no-preview --out " + Quote(d / name));
    EXPECT_EQ(run.code, 0) << run.output;
    return testing::ReadFileBytes(d / name / "000007.png");
  };
  const std::string by_default = depth("default", "");
  ASSERT_FALSE(by_default.empty());
  EXPECT_EQ(by_default, depth("w20", "--scale-window 20"));
  EXPECT_NE(by_default, depth("w1", "--scale-window 1"));
}

}  // namespace
}  // namespace hsdslam
