#include "viewer/viewer_export.h"

#include <gtest/gtest.h>

#include <fstream>
#include <string>

#include "io/error.h"
#include "tests/testing.h"
#include "viewer/viewer_test_scene.h"

namespace hsdslam::viewer {
namespace {

TEST(ViewerExport, Base64MatchesRfc4648Vectors) {
  EXPECT_EQ(Base64(""), "");
  EXPECT_EQ(Base64("f"), "Zg==");
  EXPECT_EQ(Base64("fo"), "Zm8=");
  EXPECT_EQ(Base64("foo"), "Zm9v");
  EXPECT_EQ(Base64("foob"), "Zm9vYg==");
  EXPECT_EQ(Base64("fooba"), "Zm9vYmE=");
  EXPECT_EQ(Base64("foobar"), "Zm9vYmFy");
  EXPECT_EQ(Base64(std::string("\xff\x00\x80", 3)), "/wCA");
}

TEST(ViewerExport, DecimationKeepsAnEvenStrideOfAtMostTheLimit) {
  EXPECT_EQ(DecimationIndices(5, 10), (std::vector<size_t>{0, 1, 2, 3, 4}));
  EXPECT_EQ(DecimationIndices(10, 5), (std::vector<size_t>{0, 2, 4, 6, 8}));
  const std::vector<size_t> odd = DecimationIndices(1'000'003, 1000);
  ASSERT_EQ(odd.size(), 1000u);
  for (size_t i = 1; i < odd.size(); ++i) {
    EXPECT_GE(odd[i] - odd[i - 1], 1000u);
    EXPECT_LE(odd[i] - odd[i - 1], 1001u);
  }
  EXPECT_LT(odd.back(), 1'000'003u);
  EXPECT_TRUE(DecimationIndices(0, 10).empty());
}

TEST(ViewerExport, SelectPointsKeepsEveryField) {
  io::PointCloud c;
  for (int i = 0; i < 4; ++i) {
    c.points.emplace_back(float(i), 0.f, 0.f);
    c.colors.push_back({uint8_t(i), 0, 0});
    c.extra["confidence"].push_back(10.f * i);
  }
  const io::PointCloud s = SelectPoints(c, {1, 3});
  ASSERT_EQ(s.size(), 2u);
  EXPECT_EQ(s.points[1].x(), 3.f);
  EXPECT_EQ(s.colors[0][0], 1);
  EXPECT_EQ(s.extra.at("confidence")[1], 30.f);
  EXPECT_TRUE(s.normals.empty());
}

TEST(ViewerExport, OptionsRejectBadValues) {
  ViewerOptions o;
  EXPECT_NO_THROW(o.Check());
  o.max_points = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = ViewerOptions{};
  o.jpeg_quality = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = ViewerOptions{};
  o.thumbnail_width = 4;
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

TEST(ViewerExport, ReadsTheRunOutputs) {
  const auto dir = hsdslam::testing::TempDir("run");
  WriteTestRun(dir, 200, 20);
  ViewerOptions options;
  options.max_points = 100;
  const ViewerData d = LoadRunOutputs(dir, {}, options);
  EXPECT_EQ(d.map_points_total, 200u);
  EXPECT_EQ(d.map.size(), 100u);
  ASSERT_EQ(d.map.colors.size(), 100u);
  EXPECT_EQ(d.map.extra.at("confidence").size(), 100u);
  ASSERT_EQ(d.estimate.size(), 20u);
  EXPECT_EQ(d.frame_of_pose[7], 7u);
  ASSERT_EQ(d.keyframe.size(), 20u);
  EXPECT_EQ(d.keyframe[0], 1);
  EXPECT_EQ(d.keyframe[1], 0);
  EXPECT_EQ(d.keyframe[5], 1);
  ASSERT_EQ(d.loops.size(), 1u);
  EXPECT_EQ(d.loops[0], (std::pair<size_t, size_t>{19, 2}));
  EXPECT_TRUE(d.error.empty());
}

TEST(ViewerExport, ColoursByErrorAgainstAReference) {
  const auto dir = hsdslam::testing::TempDir("run");
  WriteTestRun(dir, 50, 5);
  // The reference: the same plane 0.25 m lower (+y), so every point is 0.25 m off.
  io::PointCloud ref = io::ReadPly(dir / "map.ply");
  for (auto& p : ref.points) p.y() += 0.25f;
  io::WritePly(dir / "ref.ply", ref);
  ViewerSources sources;
  sources.reference = dir / "ref.ply";
  const ViewerData d = LoadRunOutputs(dir, sources, {});
  ASSERT_EQ(d.error.size(), 50u);
  for (float e : d.error) EXPECT_NEAR(e, 0.25f, 1e-4f);
}

TEST(ViewerExport, PageInlinesThreeAndTheData) {
  const auto dir = hsdslam::testing::TempDir("run");
  WriteTestRun(dir, 30, 4);
  const size_t bytes = WriteViewer(dir, dir / "viewer.html", {}, {});
  std::ifstream in(dir / "viewer.html", std::ios::binary);
  const std::string page((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(page.size(), bytes);
  EXPECT_EQ(page.find("@THREE_BASE64@"), std::string::npos);
  EXPECT_EQ(page.find("@DATA_JSON@"), std::string::npos);
  EXPECT_NE(page.find("\"three\": \"data:text/javascript;base64,"), std::string::npos);
  EXPECT_NE(page.find("\"count\":30"), std::string::npos);
  EXPECT_EQ(page.find("http://"), page.find("http://www.w3.org"));  // no network fetches
  EXPECT_FALSE(std::filesystem::exists(dir / "viewer.html.tmp"));
}

TEST(ViewerExport, EmptyOrMissingOutputsGiveAnEmptyPageOrAClearError) {
  const auto dir = hsdslam::testing::TempDir("empty");
  const ViewerData d = LoadRunOutputs(dir, {}, {});
  EXPECT_EQ(d.map.size(), 0u);
  EXPECT_TRUE(d.estimate.empty());
  EXPECT_NO_THROW(RenderViewerHtml(d));
  EXPECT_THROW(LoadRunOutputs(dir / "absent", {}, {}), io::IoError);
  std::ofstream(dir / "frames.csv") << "frame,timestamp\n0,zero\n";
  EXPECT_THROW(LoadRunOutputs(dir, {}, {}), io::IoError);
  std::ofstream(dir / "frames.csv") << "frame,timestamp\n0,0.0\n";
  std::ofstream(dir / "map.ply") << "not a ply file\n";
  EXPECT_THROW(LoadRunOutputs(dir, {}, {}), io::IoError);
}

}  // namespace
}  // namespace hsdslam::viewer
