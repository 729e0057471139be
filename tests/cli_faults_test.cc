// Faults a real run meets, through the program as a user runs it: an undecodable image mid-
// sequence, a missing or wrong-size depth file, all-black frames, a truncated LiDAR scan, and
// Ctrl-C (SIGINT) mid-run. Each run must complete (or stop cleanly), report the frames, and leave
// every output valid and parseable.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "tests/cli.h"
#include "tests/testing.h"

namespace hsdslam {
namespace {

namespace fs = std::filesystem;
using testing::Quote;
using testing::ReadJson;
using testing::RunHsdslam;

std::vector<std::string> Lines(const fs::path& file) {
  std::ifstream in(file);
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  return lines;
}

// The status column of frames.csv, by row.
std::vector<std::string> Statuses(const fs::path& frames_csv) {
  std::vector<std::string> out;
  const std::vector<std::string> lines = Lines(frames_csv);
  for (size_t i = 1; i < lines.size(); ++i) {
    const size_t a = lines[i].find(',', lines[i].find(',') + 1);
    out.push_back(lines[i].substr(a + 1, lines[i].find(',', a + 1) - a - 1));
  }
  return out;
}

// Every output a tracking command writes parses, and agrees on the number of frames processed.
void ExpectValidOutputs(const fs::path& out, size_t processed) {
  const nlohmann::json s = ReadJson(out / "summary.json");
  EXPECT_EQ(s["frames_processed"].get<size_t>(), processed);
  EXPECT_EQ(Lines(out / "frames.csv").size(), processed + 1);
  EXPECT_EQ(Lines(out / "trajectory.kitti").size(), processed);
  for (const char* tum : {"trajectory.tum", "trajectory_online.tum"}) {
    for (const std::string& line : Lines(out / tum)) {
      double v[8];
      EXPECT_EQ(std::sscanf(line.c_str(), "%lf %lf %lf %lf %lf %lf %lf %lf", &v[0], &v[1], &v[2],
                            &v[3], &v[4], &v[5], &v[6], &v[7]),
                8)
          << tum << ": " << line;
    }
  }
  EXPECT_LE(Lines(out / "trajectory.tum").size(), processed);
}

fs::path Frame(const fs::path& seq, const char* dir, int i, const char* ext = ".png") {
  char name[16];
  std::snprintf(name, sizeof name, "%06d", i);
  return seq / "sequences" / "00" / dir / (std::string(name) + ext);
}

class CliFaults : public ::testing::Test {
 protected:
  // A short rendered drive (with LiDAR) of the test's own: ctest runs tests in parallel.
  fs::path Render(const fs::path& dir) {
    const fs::path seq = dir / "seq";
    const testing::CliResult r =
        RunHsdslam("synth --preset short --frames " + std::to_string(kFrames) +
                   " --size 320x96 --out " + Quote(seq));
    EXPECT_EQ(r.code, 0) << r.output;
    return seq;
  }
  static constexpr int kFrames = testing::kSanitizerBuild ? 24 : 60;
};

TEST_F(CliFaults, BadImagesAndDepthFilesAreSkippedOrTrackedWithoutDepth) {
  const fs::path dir = testing::TempDir("faults");
  const fs::path seq = Render(dir);
  std::ofstream(Frame(seq, "image_2", 5), std::ios::trunc) << "not a png";  // undecodable
  std::ofstream(Frame(seq, "depth", 8), std::ios::trunc) << "truncated";    // undecodable depth
  cv::imwrite(Frame(seq, "predicted_depth", 10).string(), cv::Mat(7, 9, CV_16UC1, cv::Scalar(900)));
  fs::remove(Frame(seq, "predicted_depth", 11));
  for (int i = 13; i <= 15; ++i) {  // all black
    cv::imwrite(Frame(seq, "image_2", i).string(), cv::Mat(96, 320, CV_8UC3, cv::Scalar::all(0)));
  }
  const fs::path out = dir / "out";
  const testing::CliResult r =
      RunHsdslam("run " + Quote(seq) + " --depth predicted --no-render --out " + Quote(out));
  ASSERT_EQ(r.code, 0) << r.output;
  ExpectValidOutputs(out, kFrames);
  const std::vector<std::string> status = Statuses(out / "frames.csv");
  ASSERT_EQ(status.size(), static_cast<size_t>(kFrames));
  EXPECT_EQ(status[5], "skipped");  // the image cannot be decoded
  // The sequence's own depth file is broken, but --depth predicted never reads it (the runner loads
  // only what the depth source needs: io::FrameRequest).
  EXPECT_NE(status[8], "skipped");
  EXPECT_NE(status[10], "skipped");  // wrong-size predicted depth: tracked without it
  EXPECT_NE(status[11], "skipped");  // missing predicted depth: likewise
  const nlohmann::json s = ReadJson(out / "summary.json");
  EXPECT_EQ(s["frames_skipped"].get<int>(), 1);
  // The 9x7 map is not stretched over the 320x96 image: the one depth warning of the run.
  EXPECT_EQ(s["warnings"].value("depth", 0), 1) << s["warnings"].dump();
  EXPECT_NE(r.output.find("9x7 map does not fit the 320x96 camera"), std::string::npos) << r.output;
  for (int i = 13; i <= 15; ++i) EXPECT_EQ(status[i], "lost") << i;  // nothing to track
  EXPECT_EQ(status[0], "tracked");
  // Honest counts: the summary, frames.csv and trajectory.tum agree; lost frames are not in the
  // TUM file nor in the ATE.
  const size_t lost = static_cast<size_t>(std::count(status.begin(), status.end(), "lost"));
  EXPECT_EQ(s["frames_lost"].get<size_t>(), lost);
  const size_t with_pose = s["frames_with_pose"].get<size_t>();
  EXPECT_EQ(with_pose, kFrames - lost - 1);
  EXPECT_EQ(Lines(out / "trajectory.tum").size(), with_pose);
  ASSERT_TRUE(s.contains("ate_pairs"));
  EXPECT_EQ(s["ate_pairs"].get<size_t>(), with_pose);
}

// A frame missing from a channel is found when the sequence is opened (the readers check every
// channel covers every frame), so the run stops before its first frame with the file's name.
TEST_F(CliFaults, AMissingDepthFileIsReportedBeforeTheRun) {
  const fs::path dir = testing::TempDir("missing");
  const fs::path seq = Render(dir);
  fs::remove(Frame(seq, "depth", 8));
  const testing::CliResult r =
      RunHsdslam("sparse " + Quote(seq) + " --depth sensor --out " + Quote(dir / "out"));
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("error:"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("000008.png"), std::string::npos) << r.output;
}

TEST_F(CliFaults, ATruncatedLidarScanCostsOnlyThatFramesDepth) {
  const fs::path dir = testing::TempDir("lidar");
  const fs::path seq = Render(dir);
  const fs::path scan = Frame(seq, "velodyne", 4, ".bin");
  ASSERT_TRUE(fs::exists(scan));
  fs::resize_file(scan, fs::file_size(scan) / 2 + 3);  // not a whole number of points
  const fs::path out = dir / "out";
  const testing::CliResult r =
      RunHsdslam("sparse " + Quote(seq) + " --depth lidar --frames 12 --out " + Quote(out));
  ASSERT_EQ(r.code, 0) << r.output;
  ExpectValidOutputs(out, 12);
  EXPECT_GE(ReadJson(out / "summary.json")["warnings"].value("depth", 0), 1);
}

TEST_F(CliFaults, SigintStopsAfterTheCurrentFrameWithEveryOutputWritten) {
  const fs::path dir = testing::TempDir("sigint");
  const fs::path seq = Render(dir);
  const fs::path out = dir / "out";
  // In the background, then SIGINT once a few frames are done (giving up after 60 s).
  const std::string cmd = std::string(HSDSLAM_BINARY) + " run " + Quote(seq) +
                          " --depth gt --no-render --out " + Quote(out) + " & pid=$!; i=0; " +
                          "while [ \"$(cat " + Quote(out / "frames.csv") +
                          " 2>/dev/null | wc -l)\" -lt 4 ] && [ $i -lt 3000 ]; do sleep 0.02; "
                          "i=$((i+1)); done; kill -INT $pid; wait $pid; echo rc=$?";
  const testing::CliResult r = testing::RunShell(cmd);
  ASSERT_NE(r.output.find("rc=130"), std::string::npos) << r.output;
  const nlohmann::json s = ReadJson(out / "summary.json");
  EXPECT_TRUE(s["interrupted"].get<bool>());
  const size_t processed = s["frames_processed"].get<size_t>();
  EXPECT_GE(processed, 3u);
  EXPECT_LT(processed, static_cast<size_t>(kFrames));
  ExpectValidOutputs(out, processed);
  EXPECT_TRUE(fs::exists(out / "map.ply"));
}

}  // namespace
}  // namespace hsdslam
