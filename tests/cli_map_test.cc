// System tests of --save-map / --load-map / --localize: a map saved by one run, a second run that
// starts elsewhere on the mapped road, relocalises into it and reports poses in its frame.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "dense/surfel_map_io.h"
#include "io/trajectory.h"
#include "tests/cli.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

namespace fs = std::filesystem;
using testing::Quote;
using testing::ReadJson;
using testing::RunHsdslam;

// TUM trajectory: timestamp -> position.
std::map<double, Eigen::Vector3d> ReadTumPositions(const fs::path& file) {
  std::map<double, Eigen::Vector3d> out;
  std::ifstream in(file);
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream s(line);
    double t, x, y, z;
    s >> t >> x >> y >> z;
    out[t] = {x, y, z};
  }
  return out;
}

// Each test renders its own sequence: CTest runs the tests of this file as parallel processes.
class CliMap : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = testing::TempDir("map");
    const testing::CliResult r =
        RunHsdslam("synth --preset short --frames " + std::to_string(kFrames) +
                   " --size 320x96 --no-lidar --out " + Quote(dir_ / "seq"));
    ASSERT_EQ(r.code, 0) << r.output;
  }
  static constexpr int kFrames = testing::kSanitizerBuild ? 30 : 60;
  fs::path dir_;
};

TEST_F(CliMap, LocalisationRunFindsItselfInTheSavedMapAndLeavesItUnchanged) {
  const fs::path& d = dir_;
  const int mapped = kFrames * 2 / 3;
  testing::CliResult r =
      RunHsdslam("sparse " + Quote(d / "seq") + " --depth gt --frames " + std::to_string(mapped) +
                 " --save-map " + Quote(d / "map") + " --out " + Quote(d / "a"));
  ASSERT_EQ(r.code, 0) << r.output;
  for (const char* f : {"sparse.map", "vocabulary.voc"}) EXPECT_TRUE(fs::exists(d / "map" / f));
  const nlohmann::json a = ReadJson(d / "a" / "summary.json");

  const int start = kFrames / 3;
  // Localisation mode adds no points, so it tracks only on mapped road: frames [start, mapped).
  r = RunHsdslam("sparse " + Quote(d / "seq") + " --depth gt --first " + std::to_string(start) +
                 " --frames " + std::to_string(mapped - start) + " --load-map " + Quote(d / "map") +
                 " --localize --save-map " + Quote(d / "map2") + " --out " + Quote(d / "b"));
  ASSERT_EQ(r.code, 0) << r.output;
  const nlohmann::json b = ReadJson(d / "b" / "summary.json");
  EXPECT_EQ(b["keyframes"], a["keyframes"]);
  EXPECT_EQ(b["map_points"], a["map_points"]);
  EXPECT_EQ(b["frame_status"].value("relocalised", 0), 1) << b.dump();
  EXPECT_EQ(b["frames_lost"].get<int>(), 0) << b.dump();
  std::ifstream csv(d / "b" / "frames.csv");
  std::string header, first_row;
  std::getline(csv, header);
  std::getline(csv, first_row);
  EXPECT_NE(first_row.find(",relocalised,"), std::string::npos) << first_row;
  // Poses in the map's frame: the frames both runs tracked agree without any alignment.
  const auto pa = ReadTumPositions(d / "a" / "trajectory.tum");
  const auto pb = ReadTumPositions(d / "b" / "trajectory.tum");
  int common = 0;
  for (const auto& [t, p] : pb) {
    auto it = pa.find(t);
    if (it == pa.end()) continue;
    ++common;
    // Run a's poses are final (after its BA), run b's are tracked against that final map.
    EXPECT_LT((it->second - p).norm(), 0.1) << "t " << t;
  }
  EXPECT_EQ(common, mapped - start);
  // Localisation leaves the map's structure as loaded (only tracking counters may move).
  EXPECT_EQ(fs::file_size(d / "map" / "sparse.map"), fs::file_size(d / "map2" / "sparse.map"));
}

// Without --localize the loaded map grows: the run tracks past the mapped road.
TEST_F(CliMap, ContinuingExtendsTheLoadedMap) {
  const fs::path& d = dir_;
  const int mapped = kFrames / 2;
  testing::CliResult r =
      RunHsdslam("sparse " + Quote(d / "seq") + " --depth gt --frames " + std::to_string(mapped) +
                 " --save-map " + Quote(d / "emap") + " --out " + Quote(d / "e1"));
  ASSERT_EQ(r.code, 0) << r.output;
  r = RunHsdslam("sparse " + Quote(d / "seq") + " --depth gt --first " +
                 std::to_string(mapped - 5) + " --load-map " + Quote(d / "emap") + " --out " +
                 Quote(d / "e2"));
  ASSERT_EQ(r.code, 0) << r.output;
  const nlohmann::json e1 = ReadJson(d / "e1" / "summary.json");
  const nlohmann::json e2 = ReadJson(d / "e2" / "summary.json");
  EXPECT_GT(e2["keyframes"].get<int>(), e1["keyframes"].get<int>());
  EXPECT_EQ(e2["frames_lost"].get<int>(), 0) << e2.dump();
  EXPECT_EQ(e2["frame_status"].value("relocalised", 0), 1) << e2.dump();
}

TEST_F(CliMap, DenseSavesTheFullSurfelMapThatReloadsByteIdentical) {
  const fs::path& d = dir_;
  const testing::CliResult r =
      RunHsdslam("dense " + Quote(d / "seq") + " --depth gt --frames 10 --no-render --save-map " +
                 Quote(d / "dmap") + " --out " + Quote(d / "dense"));
  ASSERT_EQ(r.code, 0) << r.output;
  const dense::LoadedSurfelMap m = dense::LoadSurfelMap(d / "dmap" / "surfels.map");
  EXPECT_EQ(static_cast<int>(m.map.size()), ReadJson(d / "dense" / "summary.json")["surfels"]);
  dense::SaveSurfelMap(d / "again.map", m.map, m.now);
  EXPECT_EQ(testing::ReadFileBytes(d / "dmap" / "surfels.map"),
            testing::ReadFileBytes(d / "again.map"));
}

// The hybrid system (`run`): the second run relocalises into the sparse map, places the camera in
// the loaded surfel map there and goes on fusing into it (or, with --localize, only tracks).
TEST_F(CliMap, RunContinuesTheSavedHybridMapOrLocalisesInIt) {
  const fs::path& d = dir_;
  const int mapped = kFrames * 2 / 3, start = kFrames / 3;
  testing::CliResult r = RunHsdslam(
      "run " + Quote(d / "seq") + " --depth gt --frames " + std::to_string(mapped) +
      " --no-render --no-viewer --save-map " + Quote(d / "hmap") + " --out " + Quote(d / "h1"));
  ASSERT_EQ(r.code, 0) << r.output;
  for (const char* f : {"sparse.map", "surfels.map", "hybrid.map", "vocabulary.voc"}) {
    EXPECT_TRUE(fs::exists(d / "hmap" / f)) << f;
  }
  const nlohmann::json h1 = ReadJson(d / "h1" / "summary.json");
  const auto p1 = ReadTumPositions(d / "h1" / "trajectory.tum");
  std::map<long, Eigen::Vector3d> gt;  // by stamp in ms
  const io::Trajectory truth = io::ReadKittiTrajectory(d / "seq" / "poses" / "00.txt");
  for (size_t i = 0; i < truth.size(); ++i) {
    gt[std::lround(truth.stamps[i] * 1e3)] = truth.poses[i].Translation();
  }
  for (const bool localize : {false, true}) {
    const fs::path out = d / (localize ? "h2l" : "h2");
    // Localisation adds nothing to the map, so it stays on mapped road: frames [start, mapped).
    const int frames = localize ? mapped - start : kFrames - start;
    r = RunHsdslam("run " + Quote(d / "seq") + " --depth gt --first " + std::to_string(start) +
                   " --frames " + std::to_string(frames) + " --no-render --no-viewer --load-map " +
                   Quote(d / "hmap") + (localize ? " --localize" : "") + " --save-map " +
                   Quote(out / "map") + " --out " + Quote(out));
    ASSERT_EQ(r.code, 0) << r.output;
    const nlohmann::json h2 = ReadJson(out / "summary.json");
    EXPECT_EQ(h2["frame_status"].value("relocalised", 0), 1) << h2.dump();
    EXPECT_EQ(h2["pose_reason"].value("awaiting-map", 0), 0) << h2.dump();
    const dense::LoadedSurfelMap m1 = dense::LoadSurfelMap(d / "hmap" / "surfels.map");
    const dense::LoadedSurfelMap m2 = dense::LoadSurfelMap(out / "map" / "surfels.map");
    EXPECT_EQ(m2.now, m1.now + frames) << "the surfels' clock goes on";
    if (localize) {
      EXPECT_EQ(h2["surfels"], h1["surfels"]);
      EXPECT_EQ(m2.map.size(), m1.map.size());
    } else {
      // The drive past the mapped road adds surfels (born after the load) and the loaded ones stay
      // in the map (fusion may merge or cull some, so the total need not grow).
      size_t born_after = 0, loaded = 0;
      m2.map.ForEach([&](const dense::Surfel& s) { ++(s.t0 >= m1.now ? born_after : loaded); });
      EXPECT_GT(born_after, 0u);
      EXPECT_GT(loaded, 0u) << "the loaded surfels are part of the continued map";
      std::printf("continued map: %zu loaded surfels kept of %zu, %zu new\n", loaded, m1.map.size(),
                  born_after);
    }
    // Poses in the map's frame: where both runs went they agree without alignment (RMS within
    // 0.1 m), and no frame of the second run is far from the truth, whose frame the map's is
    // (frame 0 at the origin). Single frames of the two runs differ by up to 0.36 m: where the
    // dense alignment fails a frame takes its sparse pose, which at 320x96 can be that far off.
    int common = 0;
    double sum2 = 0, worst = 0;
    for (const auto& [t, p] : ReadTumPositions(out / "trajectory.tum")) {
      const auto it = p1.find(t);
      if (it == p1.end()) continue;
      ++common;
      const double e = (it->second - p).norm();
      sum2 += e * e;
      worst = std::max(worst, (gt.at(std::lround(t * 1e3)) - p).norm());
    }
    EXPECT_EQ(common, mapped - start);
    const double rms = common > 0 ? std::sqrt(sum2 / common) : 0.0;
    std::printf(
        "%s: poses agree with the first run's to %.3f m RMS; %.3f m from the truth at "
        "worst\n",
        localize ? "localize" : "continue", rms, worst);
    EXPECT_LT(rms, 0.1) << (localize ? "localize" : "continue");
    EXPECT_LT(worst, 0.25) << (localize ? "localize" : "continue");
  }
  r = RunHsdslam("run " + Quote(d / "seq") + " --depth gt --mode dense --load-map " +
                 Quote(d / "hmap") + " --no-render --no-viewer --out " + Quote(d / "h3"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("mode dense cannot continue"), std::string::npos) << r.output;
}

TEST_F(CliMap, BadMapFoldersAreClearErrors) {
  const fs::path& d = dir_;
  testing::CliResult r = RunHsdslam("sparse " + Quote(d / "seq") + " --depth gt --load-map " +
                                    Quote(d / "nowhere") + " --out " + Quote(d / "bad1"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("nowhere"), std::string::npos) << r.output;
  fs::create_directories(d / "corrupt");
  std::ofstream(d / "corrupt" / "sparse.map") << "not a map";
  std::ofstream(d / "corrupt" / "vocabulary.voc") << "not a vocabulary";
  r = RunHsdslam("sparse " + Quote(d / "seq") + " --depth gt --vocab-frames 5 --load-map " +
                 Quote(d / "corrupt") + " --out " + Quote(d / "bad2"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("corrupt"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("terminate"), std::string::npos) << r.output;
  // A sparse command's map folder given to `run`: no surfels, nothing ties the two worlds.
  r = RunHsdslam("sparse " + Quote(d / "seq") + " --depth gt --frames 8 --save-map " +
                 Quote(d / "half") + " --out " + Quote(d / "half_run"));
  ASSERT_EQ(r.code, 0) << r.output;
  r = RunHsdslam("run " + Quote(d / "seq") + " --depth gt --load-map " + Quote(d / "half") +
                 " --no-render --no-viewer --out " + Quote(d / "bad4"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("hybrid.map"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("terminate"), std::string::npos) << r.output;
  r = RunHsdslam("sparse " + Quote(d / "seq") + " --depth gt --localize --out " +
                 Quote(d / "bad3"));
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("--load-map"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace hsdslam
