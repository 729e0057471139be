// `--config` / `--print-config` of the tracking commands, end to end: the printed configuration
// run again gives byte-identical outputs, flags override the file, typos are errors.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <utility>

#include "tests/cli.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

namespace fs = std::filesystem;
using testing::Quote;
using testing::ReadJson;
using testing::RunHsdslam;

std::string Slurp(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

class CliConfig : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = testing::TempDir("config");
    const testing::CliResult r = RunHsdslam(
        "synth --preset short --frames 20 --size 320x96 --no-lidar --out " + Quote(dir_ / "seq"));
    ASSERT_EQ(r.code, 0) << r.output;
  }
  // `hsdslam CMD SEQ ARGS`, its output in `out` when given.
  testing::CliResult Run(const std::string& cmd, const std::string& args) {
    return RunHsdslam(cmd + " " + Quote(dir_ / "seq") + " " + args);
  }
  fs::path dir_;
};

TEST_F(CliConfig, PrintedConfigRunsAgainWithByteIdenticalOutputs) {
  for (const std::string cmd : {"sparse", "dense", "run"}) {
    const fs::path c = dir_ / (cmd + ".json");
    testing::CliResult r = Run(cmd, "--depth gt --frames 15 --print-config > " + Quote(c));
    ASSERT_EQ(r.code, 0) << Slurp(c);
    const nlohmann::json config = ReadJson(c);  // parses: nothing else went to stdout
    EXPECT_EQ(config["command"], cmd);
    EXPECT_EQ(config["frames"], 15);
    EXPECT_EQ(config["depth"]["source"], "gt");
    r = Run(cmd, "--depth gt --frames 15 --out " + Quote(dir_ / (cmd + "_flags")));
    ASSERT_EQ(r.code, 0) << r.output;
    r = Run(cmd, "--config " + Quote(c) + " --out " + Quote(dir_ / (cmd + "_file")));
    ASSERT_EQ(r.code, 0) << r.output;
    for (const char* f : {"trajectory.tum", "trajectory.kitti", "config.json"}) {
      EXPECT_EQ(Slurp(dir_ / (cmd + "_flags") / f), Slurp(dir_ / (cmd + "_file") / f))
          << cmd << " " << f;
    }
    EXPECT_EQ(Slurp(dir_ / (cmd + "_file") / "config.json"), Slurp(c));
  }
}

TEST_F(CliConfig, FlagsOverrideTheFileAndTheFileOverridesDefaults) {
  const fs::path c = dir_ / "partial.json";
  std::ofstream(c) << R"({"frames": 12, "sparse": {"orb": {"num_features": 700}, "th_depth": 30}})";
  const fs::path printed = dir_ / "printed.json";
  const testing::CliResult r =
      Run("sparse",
          "--depth gt --config " + Quote(c) + " --th-depth 35 --print-config > " + Quote(printed));
  ASSERT_EQ(r.code, 0) << Slurp(printed);
  const nlohmann::json p = ReadJson(printed);
  EXPECT_EQ(p["frames"], 12);                          // from the file
  EXPECT_EQ(p["sparse"]["orb"]["num_features"], 700);  // from the file
  EXPECT_EQ(p["sparse"]["th_depth"], 35.0);            // the flag wins
  EXPECT_EQ(p["sparse"]["depth_weight"], 10.0);        // --depth gt's resolved default
}

TEST_F(CliConfig, UnknownKeysAndOtherCommandsConfigsAreErrors) {
  const fs::path typo = dir_ / "typo.json";
  std::ofstream(typo) << R"({"sparse": {"orb": {"num_featurs": 700}}})";
  testing::CliResult r = Run("sparse", "--config " + Quote(typo) + " --out " + Quote(dir_ / "o"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("config.sparse.orb.num_featurs"), std::string::npos) << r.output;
  const fs::path dense = dir_ / "dense.json";
  r = Run("dense", "--depth gt --print-config > " + Quote(dense));
  ASSERT_EQ(r.code, 0);
  r = Run("sparse", "--config " + Quote(dense) + " --out " + Quote(dir_ / "o"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("error:"), std::string::npos) << r.output;
}

// The depth source sets the noise model and stable threshold only where the configuration leaves
// them "from-source": values a file sets are what the run uses.
TEST_F(CliConfig, NoiseSetInTheFileIsKept) {
  const fs::path c = dir_ / "noise.json";
  std::ofstream(c) << R"({"frames": 5, "dense": {"map": {"c_stable": 4.5}, "fusion": {"noise":
      {"kind": "constant", "c0": 0.03, "c1": 0, "c2": 0, "floor": 0.03}}}})";
  testing::CliResult r =
      Run("dense", "--depth gt --config " + Quote(c) + " --out " + Quote(dir_ / "kept"));
  ASSERT_EQ(r.code, 0) << r.output;
  nlohmann::json s = ReadJson(dir_ / "kept" / "summary.json");
  EXPECT_EQ(s["stable_confidence"], 4.5);
  EXPECT_NE(s["depth_noise"].get<std::string>().find("constant"), std::string::npos) << s;
  // Without the file: gt's exact-depth model, its threshold and tracking against all surfels.
  r = Run("dense", "--depth gt --frames 5 --out " + Quote(dir_ / "source"));
  ASSERT_EQ(r.code, 0) << r.output;
  s = ReadJson(dir_ / "source" / "summary.json");
  EXPECT_EQ(s["stable_confidence"], 3.0);
  EXPECT_EQ(s["stable_tracking_coverage"], 0.0);
  EXPECT_NE(s["depth_noise"].get<std::string>().find("exact"), std::string::npos) << s;
  const nlohmann::json written = ReadJson(dir_ / "source" / "config.json");
  EXPECT_EQ(written["dense"]["fusion"]["noise"]["kind"], "from-source");
}

// The depth cut-off follows the source (40 m for network-like relative noise, 80 m otherwise)
// unless --depth-cutoff sets it.
TEST_F(CliConfig, DepthCutoffFollowsTheSource) {
  const std::pair<std::string, double> cases[] = {
      {"dense --depth gt", 80.0},
      {"dense --depth predicted", 40.0},
      {"dense --depth predicted --depth-cutoff 25", 25.0},
      {"run --depth predicted", 40.0},
      {"run --depth gt --depth-cutoff 30", 30.0}};
  int i = 0;
  for (const auto& [args, cutoff] : cases) {
    const fs::path out = dir_ / ("cutoff" + std::to_string(i++));
    const testing::CliResult r =
        Run(args.substr(0, args.find(' ')), args.substr(args.find(' ') + 1) +
                                                " --frames 5 --no-render "
                                                "--out " +
                                                Quote(out));
    ASSERT_EQ(r.code, 0) << args << "\n" << r.output;
    EXPECT_EQ(ReadJson(out / "summary.json")["depth_cutoff_m"], cutoff) << args;
  }
}

// The keypoint depth-edge test follows the source (0.03 for network-like depth, off for measured
// depth) unless --depth-edge sets it.
TEST_F(CliConfig, DepthEdgeFollowsTheSource) {
  const std::pair<std::string, double> cases[] = {{"sparse --depth gt", 0.0},
                                                  {"sparse --depth predicted", 0.03},
                                                  {"sparse --depth predicted --depth-edge 0", 0.0},
                                                  {"sparse --depth gt --depth-edge 0.05", 0.05},
                                                  {"run --depth predicted", 0.03}};
  int i = 0;
  for (const auto& [args, edge] : cases) {
    const fs::path printed = dir_ / ("edge" + std::to_string(i++) + ".json");
    const testing::CliResult r =
        Run(args.substr(0, args.find(' ')),
            args.substr(args.find(' ') + 1) + " --print-config > " + Quote(printed));
    ASSERT_EQ(r.code, 0) << args << "\n" << Slurp(printed);
    const nlohmann::json c = ReadJson(printed);
    const nlohmann::json& sparse = c.contains("hybrid") ? c["hybrid"]["sparse"] : c["sparse"];
    EXPECT_EQ(sparse["depth_edge_threshold"], edge) << args;
  }
}

// The presets in configs/ load for every tracking command and set what they say.
TEST_F(CliConfig, PresetsLoad) {
  const fs::path configs = fs::path(HSDSLAM_SOURCE_DIR) / "configs";
  const std::pair<const char*, const char*> presets[] = {{"town.json", "predicted"},
                                                         {"kitti.json", "stereo"}};
  for (const auto& [file, source] : presets) {
    for (const char* cmd : {"sparse", "dense", "run"}) {
      const fs::path printed = dir_ / (std::string(cmd) + "_" + file);
      const testing::CliResult r =
          Run(cmd, "--config " + Quote(configs / file) + " --print-config > " + Quote(printed));
      ASSERT_EQ(r.code, 0) << Slurp(printed);
      const nlohmann::json p = ReadJson(printed);
      EXPECT_EQ(p["depth"]["source"], source) << cmd << " " << file;
    }
  }
  EXPECT_EQ(ReadJson(dir_ / "run_town.json")["depth"]["scale"]["method"], "ground");
  const nlohmann::json tum = ReadJson(configs / "tum-7scenes.json");
  EXPECT_EQ(tum["depth"]["source"], "sensor");
}

}  // namespace
}  // namespace hsdslam
