#include "dense/surfel_export.h"

#include <fstream>
#include <string>

#include <gtest/gtest.h>

#include "tests/testing.h"

namespace hsdslam::dense {
namespace {

TEST(SurfelExport, StableSurfelsRoundTripThroughPly) {
  SurfelMap map;
  Surfel a;
  a.position = {1.0f, 2.0f, 3.0f};
  a.normal = {0.0f, 0.6f, -0.8f};
  a.radius = 0.02f;
  a.confidence = 12.5f;
  a.color = {10, 20, 30};
  a.t = 7;
  a.t0 = 3;
  map.Add(a);
  Surfel unstable = a;
  unstable.confidence = 2.0f;
  map.Add(unstable);
  const io::PointCloud cloud = StableSurfelCloud(map);
  ASSERT_EQ(cloud.size(), 1u);
  const auto file = hsdslam::testing::TempDir("ply") / "map.ply";
  io::WritePly(file, cloud);
  std::ifstream in(file, std::ios::binary);
  std::string first, format;
  std::getline(in, first);
  std::getline(in, format);
  EXPECT_EQ(first, "ply");
  EXPECT_EQ(format, "format binary_little_endian 1.0");
  const io::PointCloud back = io::ReadPly(file);
  ASSERT_EQ(back.size(), 1u);
  EXPECT_TRUE(back.points[0].isApprox(a.position));
  ASSERT_EQ(back.normals.size(), 1u);
  EXPECT_TRUE(back.normals[0].isApprox(a.normal));
  ASSERT_EQ(back.colors.size(), 1u);
  EXPECT_EQ(back.colors[0], a.color);
  for (const char* name : {"radius", "confidence", "t", "t0"}) {
    ASSERT_TRUE(back.extra.count(name)) << name;
  }
  EXPECT_FLOAT_EQ(back.extra.at("radius")[0], 0.02f);
  EXPECT_FLOAT_EQ(back.extra.at("confidence")[0], 12.5f);
  EXPECT_FLOAT_EQ(back.extra.at("t")[0], 7.0f);
  EXPECT_FLOAT_EQ(back.extra.at("t0")[0], 3.0f);
}

}  // namespace
}  // namespace hsdslam::dense
