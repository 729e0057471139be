// The viewer page in a real browser: headless Chromium (WebGL through SwiftShader) loads a page
// made from a small known run, and the test reads back what the page reports and what it drew.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <sstream>
#include <string>

#include "tests/shell.h"
#include "tests/testing.h"
#include "viewer/viewer_export.h"
#include "viewer/viewer_test_scene.h"

namespace hsdslam::viewer {
namespace {

namespace fs = std::filesystem;

// HSDSLAM_CHROMIUM, else the first of Debian's and Google's names on PATH.
std::optional<fs::path> FindChromium() {
  if (const char* env = std::getenv("HSDSLAM_CHROMIUM"); env != nullptr && *env != '\0') {
    return fs::path(env);
  }
  const char* path = std::getenv("PATH");
  std::stringstream dirs(path != nullptr ? path : "");
  std::string dir;
  while (std::getline(dirs, dir, ':')) {
    for (const char* name : {"chromium", "chromium-browser", "google-chrome"}) {
      const fs::path p = fs::path(dir) / name;
      if (fs::exists(p)) return p;
    }
  }
  return std::nullopt;
}

using ChromiumRun = testing::CliResult;

// What Chromium prints to stdout (its stderr is chatter).
ChromiumRun RunCommand(const std::string& cmd) { return testing::RunShell(cmd + " 2>/dev/null"); }

// Headless Chromium on `page`: software WebGL (SwiftShader), a fixed window, a generous virtual
// time budget (virtual, so a loaded machine only makes it slower, never different). `--no-sandbox`
// because CI runs as root.
std::string Chromium(const fs::path& exe, const fs::path& profile, const std::string& action,
                     const std::string& url) {
  return "timeout 300 '" + exe.string() + "' --headless --no-sandbox --no-first-run " +
         "--disable-dev-shm-usage --use-angle=swiftshader --enable-unsafe-swiftshader " +
         "--window-size=800,600 --hide-scrollbars --virtual-time-budget=60000 " +
         "--user-data-dir='" + profile.string() + "' " + action + " '" + url + "'";
}

// The status element's opening tag in the dumped DOM (std::regex is avoided: GCC 12 with the
// sanitizers reports false maybe-uninitialized warnings inside it).
std::string StatusTag(const std::string& dom) {
  const size_t id = dom.find("id=\"status\"");
  if (id == std::string::npos) return "";
  const size_t open = dom.rfind('<', id);
  const size_t close = dom.find('>', id);
  if (open == std::string::npos || close == std::string::npos) return "";
  return dom.substr(open, close - open + 1);
}

std::string Attribute(const std::string& dom, const std::string& name) {
  const std::string tag = StatusTag(dom);
  const std::string key = " " + name + "=\"";
  const size_t at = tag.find(key);
  if (at == std::string::npos) return "(absent)";
  const size_t from = at + key.size();
  const size_t to = tag.find('"', from);
  return to == std::string::npos ? "(absent)" : tag.substr(from, to - from);
}

// The status element's text (the page's error messages).
std::string StatusText(const std::string& dom) {
  const size_t id = dom.find("id=\"status\"");
  if (id == std::string::npos) return "";
  const size_t from = dom.find('>', id);
  const size_t to = from == std::string::npos ? from : dom.find('<', from);
  return to == std::string::npos ? "" : dom.substr(from + 1, to - from - 1);
}

class ViewerBrowser : public ::testing::Test {
 protected:
  void SetUp() override {
    const auto exe = FindChromium();
    if (!exe) {
      GTEST_SKIP() << "no Chromium found (apt-get install chromium, or set HSDSLAM_CHROMIUM): "
                      "the viewer was not tested in a browser";
    }
    chromium_ = *exe;
    dir_ = hsdslam::testing::TempDir("run");
    WriteTestRun(dir_, kMapPoints, 40);
    ViewerOptions options;
    options.max_points = kDrawnPoints;
    page_bytes_ = WriteViewer(dir_, dir_ / "viewer.html", {}, options);
    url_ = "file://" + fs::absolute(dir_ / "viewer.html").string();
  }

  static constexpr int kMapPoints = 6000;
  static constexpr int kDrawnPoints = 4000;  // below kMapPoints: the page gets a decimated map
  fs::path chromium_, dir_;
  size_t page_bytes_ = 0;
  std::string url_;
};

TEST_F(ViewerBrowser, LoadsWithoutErrorsAndDrawsTheDecimatedMap) {
  const ChromiumRun r = RunCommand(Chromium(chromium_, dir_ / "profile", "--dump-dom", url_));
  ASSERT_EQ(r.code, 0) << "chromium failed: " << r.output.substr(0, 2000);
  const std::string state = Attribute(r.output, "data-state");
  EXPECT_EQ(state, "ok") << "page errors: " << StatusText(r.output);
  EXPECT_EQ(Attribute(r.output, "data-errors"), "0");
  EXPECT_EQ(Attribute(r.output, "data-points"), std::to_string(kDrawnPoints));
  // Figures for the record, not asserted.
  std::cout << "viewer page: " << page_bytes_ << " bytes, load "
            << Attribute(r.output, "data-load-ms") << " ms (browser clock)\n";
  RecordProperty("page_bytes", std::to_string(page_bytes_));
  RecordProperty("load_ms", Attribute(r.output, "data-load-ms"));
}

// The top view (#top) of the plane: it lies in the middle of the image, long side vertical
// (+z points up the screen), on the dark background; its colour is the map's own.
TEST_F(ViewerBrowser, TopViewScreenshotShowsThePlaneWhereExpected) {
  const fs::path png = dir_ / "shot.png";
  const ChromiumRun r = RunCommand(
      Chromium(chromium_, dir_ / "profile", "--screenshot='" + png.string() + "'", url_ + "#top"));
  ASSERT_EQ(r.code, 0) << "chromium failed: " << r.output.substr(0, 2000);
  const cv::Mat shot = cv::imread(png.string(), cv::IMREAD_COLOR);
  ASSERT_FALSE(shot.empty()) << "no screenshot at " << png;
  ASSERT_EQ(shot.cols, 800);
  ASSERT_EQ(shot.rows, 600);
  // Plane pixels: the map's red-orange (B 30, G 40..100, R 230); background: #16181d.
  cv::Mat plane, background;
  cv::inRange(shot, cv::Scalar(0, 20, 180), cv::Scalar(80, 130, 255), plane);
  cv::inRange(shot, cv::Scalar(0x1d - 6, 0x18 - 6, 0x16 - 6),
              cv::Scalar(0x1d + 6, 0x18 + 6, 0x16 + 6), background);
  const double plane_fraction = cv::countNonZero(plane) / double(shot.total());
  const double background_fraction = cv::countNonZero(background) / double(shot.total());
  EXPECT_GT(plane_fraction, 0.03);
  EXPECT_LT(plane_fraction, 0.4);
  EXPECT_GT(background_fraction, 0.4);
  const cv::Rect box = cv::boundingRect(plane);
  EXPECT_NEAR(box.x + box.width / 2.0, 400, 40) << "plane not centred horizontally";
  EXPECT_NEAR(box.y + box.height / 2.0, 300, 40) << "plane not centred vertically";
  EXPECT_GT(box.height, 1.5 * box.width) << "the 20 m side should run up the screen";
  // The colours as stored (no colour-space conversion): R 230, G 40..100 (mean 70), B 30.
  const cv::Scalar bgr = cv::mean(shot, plane);
  EXPECT_NEAR(bgr[2], 230, 15);
  EXPECT_NEAR(bgr[1], 70, 15);
  EXPECT_NEAR(bgr[0], 30, 15);
}

}  // namespace
}  // namespace hsdslam::viewer
