// End-to-end tests of `hsdslam info`: the program itself, its JSON and its error path.
#include <sys/wait.h>

#include <cstdlib>
#include <fstream>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "io/testing_datasets.h"
#include "tests/testing.h"

namespace {

namespace fs = std::filesystem;
using hsdslam::io::testing::ReadText;

struct Result {
  int status = -1;
  std::string out, err;
};

Result RunHsdslam(const std::string& args, const fs::path& scratch) {
  const fs::path out = scratch / "stdout.txt", err = scratch / "stderr.txt";
  const std::string cmd = std::string("'") + HSDSLAM_EXE + "' " + args + " >'" + out.string() +
                          "' 2>'" + err.string() + "'";
  const int raw = std::system(cmd.c_str());
  Result r;
  r.status = WIFEXITED(raw) ? WEXITSTATUS(raw) : -1;
  r.out = ReadText(out);
  r.err = ReadText(err);
  return r;
}

nlohmann::json ReadJson(const fs::path& file) {
  std::ifstream in(file);
  return nlohmann::json::parse(in);
}

TEST(CliInfo, TumRealDataJson) {
  const fs::path dir = hsdslam::testing::SharedData("tum-rgbd/rgbd_dataset_freiburg1_xyz_first37");
  HSDSLAM_REQUIRE_DATA(dir);
  const fs::path scratch = hsdslam::testing::TempDir("cli");
  const Result r = RunHsdslam("info '" + dir.string() + "' --json '" +
                                  (scratch / "info.json").string() + "'",
                              scratch);
  ASSERT_EQ(r.status, 0) << r.err;
  EXPECT_NE(r.out.find("format:      tum-rgbd"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("channels:    color depth ground_truth"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("intrinsics: freiburg1"), std::string::npos) << r.out;  // a note
  const nlohmann::json j = ReadJson(scratch / "info.json");
  std::vector<std::string> keys;
  for (const auto& [key, value] : j.items()) keys.push_back(key);
  EXPECT_EQ(keys, (std::vector<std::string>{"baseline", "channels", "cx", "cy", "format", "frames",
                                            "fx", "fy", "gt_path_length_m", "height", "rate_hz",
                                            "width"}));
  EXPECT_EQ(j["format"], "tum-rgbd");
  EXPECT_EQ(j["frames"], 37);
  EXPECT_EQ(j["width"], 640);
  EXPECT_EQ(j["height"], 480);
  EXPECT_DOUBLE_EQ(j["fx"].get<double>(), 517.306);
  EXPECT_DOUBLE_EQ(j["cy"].get<double>(), 255.314);
  EXPECT_DOUBLE_EQ(j["baseline"].get<double>(), 0.0);
  EXPECT_DOUBLE_EQ(j["rate_hz"].get<double>(), 30.0);
  EXPECT_EQ(j["channels"], (nlohmann::json{"color", "depth", "ground_truth"}));
  EXPECT_NEAR(j["gt_path_length_m"].get<double>(), 0.3861, 5e-4);
}

TEST(CliInfo, SyntheticFoldersAndNullPathLength) {
  const fs::path scratch = hsdslam::testing::TempDir("cli");
  hsdslam::io::testing::WriteSevenScenesDataset(scratch / "scene", 3);
  Result r = RunHsdslam("info '" + (scratch / "scene").string() + "' --json '" +
                            (scratch / "a.json").string() + "'",
                        scratch);
  ASSERT_EQ(r.status, 0) << r.err;
  nlohmann::json j = ReadJson(scratch / "a.json");
  EXPECT_EQ(j["format"], "7scenes");
  EXPECT_EQ(j["frames"], 3);
  EXPECT_NEAR(j["gt_path_length_m"].get<double>(), 0.02, 1e-9);

  hsdslam::io::testing::WriteTumDataset(scratch / "tum", 2);
  fs::remove(scratch / "tum" / "groundtruth.txt");
  r = RunHsdslam("info '" + (scratch / "tum").string() + "' --json '" +
                     (scratch / "b.json").string() + "'",
                 scratch);
  ASSERT_EQ(r.status, 0) << r.err;
  j = ReadJson(scratch / "b.json");
  EXPECT_TRUE(j["gt_path_length_m"].is_null());
  EXPECT_EQ(j["channels"], (nlohmann::json{"color", "depth"}));
  EXPECT_NE(r.out.find("no groundtruth.txt"), std::string::npos) << r.out;
}

TEST(CliInfo, MissingPathIsOneErrorLine) {
  const fs::path scratch = hsdslam::testing::TempDir("cli");
  const Result r = RunHsdslam("info /nonexistent/dataset", scratch);
  EXPECT_EQ(r.status, 1);
  EXPECT_EQ(r.err, "error: /nonexistent/dataset: dataset path does not exist\n");
  EXPECT_TRUE(r.out.empty()) << r.out;

  // A folder of some other kind says what was looked for.
  const Result other = RunHsdslam("info '" + scratch.string() + "'", scratch);
  EXPECT_EQ(other.status, 1);
  EXPECT_EQ(other.err.rfind("error: ", 0), 0u) << other.err;
  EXPECT_NE(other.err.find("TUM RGB-D"), std::string::npos) << other.err;
}

TEST(CliInfo, HelpHasAnExample) {
  const fs::path scratch = hsdslam::testing::TempDir("cli");
  const Result r = RunHsdslam("info --help", scratch);
  EXPECT_EQ(r.status, 0);
  EXPECT_NE(r.out.find("Example:\n  hsdslam info"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("--json"), std::string::npos) << r.out;
}

}  // namespace

namespace {

TEST(CliInfo, ContactSheetShowsEachChosenFrameBesideItsDepth) {
  const fs::path dir = hsdslam::testing::SharedData("tum-rgbd/rgbd_dataset_freiburg1_xyz_first37");
  HSDSLAM_REQUIRE_DATA(dir);
  const fs::path scratch = hsdslam::testing::TempDir("cli");
  const fs::path sheet = scratch / "sheet.png";
  const Result r = RunHsdslam("info '" + dir.string() + "' --contact-sheet '" + sheet.string() +
                                  "' --sheet-frames 3",
                              scratch);
  ASSERT_EQ(r.status, 0) << r.err;
  const cv::Mat img = cv::imread(sheet.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(img.empty());
  // Three rows of 620x465 tiles (640x480 scaled to 620 wide), image and depth side by side.
  EXPECT_EQ(img.cols, 2 * 620);
  EXPECT_EQ(img.rows, 3 * 465);
  // The depth half of each row is not blank: TUM frames carry sensor depth.
  const cv::Mat depth_half = img(cv::Rect(620, 40, 620, 400));
  cv::Mat grey;
  cv::cvtColor(depth_half, grey, cv::COLOR_BGR2GRAY);
  EXPECT_GT(cv::countNonZero(grey), 620 * 400 / 2);
}

}  // namespace
