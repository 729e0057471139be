#include "io/ply.h"

#include <cstring>

#include <gtest/gtest.h>

#include "io/error.h"
#include "io/testing_datasets.h"
#include "tests/testing.h"

namespace hsdslam::io {
namespace {

using hsdslam::testing::IoErrorOf;

namespace fs = std::filesystem;
using testing::ReadText;
using testing::WriteText;

PointCloud TestCloud(size_t n) {
  PointCloud c;
  for (size_t i = 0; i < n; ++i) {
    const float f = static_cast<float>(i);
    c.points.emplace_back(f * 0.5f, -f, 1e3f + f / 7.0f);
    c.normals.push_back(Eigen::Vector3f(f, 1.0f, -2.0f).normalized());
    c.colors.push_back({static_cast<uint8_t>(i), static_cast<uint8_t>(255 - i), 7});
    c.extra["confidence"].push_back(f / 3.0f);
    c.extra["radius"].push_back(0.01f * f);
  }
  return c;
}

template <typename T>
void Append(std::string* s, T v) {
  char b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  s->append(b, sizeof(T));
}

TEST(Ply, BinaryRoundTripWithAllFields) {
  const fs::path file = hsdslam::testing::TempDir("ply") / "sub" / "cloud.ply";
  const PointCloud in = TestCloud(20);
  WritePly(file, in);
  const PointCloud out = ReadPly(file);
  ASSERT_EQ(out.size(), 20u);
  ASSERT_EQ(out.normals.size(), 20u);
  ASSERT_EQ(out.colors.size(), 20u);
  ASSERT_EQ(out.extra.size(), 2u);
  for (size_t i = 0; i < 20; ++i) {
    EXPECT_EQ(out.points[i], in.points[i]);  // bit-exact floats
    EXPECT_EQ(out.normals[i], in.normals[i]);
    EXPECT_EQ(out.colors[i], in.colors[i]);
    EXPECT_EQ(out.extra.at("confidence")[i], in.extra.at("confidence")[i]);
    EXPECT_EQ(out.extra.at("radius")[i], in.extra.at("radius")[i]);
  }
  // The standard header that Open3D and MeshLab read, then the 12 + 12 + 3 + 8 byte vertices.
  const std::string text = ReadText(file);
  EXPECT_EQ(text.rfind("ply\nformat binary_little_endian 1.0\n", 0), 0u);
  EXPECT_NE(text.find("element vertex 20\nproperty float x\nproperty float y\nproperty float z\n"
                      "property float nx\nproperty float ny\nproperty float nz\n"
                      "property uchar red\nproperty uchar green\nproperty uchar blue\n"
                      "property float confidence\nproperty float radius\nend_header\n"),
            std::string::npos);
  EXPECT_EQ(text.size() - (text.find("end_header\n") + 11), 20u * 35u);
}

TEST(Ply, PointsOnlyAndEmpty) {
  const fs::path dir = hsdslam::testing::TempDir("ply");
  PointCloud in;
  in.points = {{1, 2, 3}, {-4, 5.5f, 6}};
  WritePly(dir / "points.ply", in);
  const PointCloud out = ReadPly(dir / "points.ply");
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out.points[1], Eigen::Vector3f(-4, 5.5f, 6));
  EXPECT_TRUE(out.normals.empty());
  EXPECT_TRUE(out.colors.empty());
  EXPECT_TRUE(out.extra.empty());

  WritePly(dir / "empty.ply", PointCloud{});
  EXPECT_EQ(ReadPly(dir / "empty.ply").size(), 0u);
}

TEST(Ply, WriterRejectsInconsistentClouds) {
  const fs::path dir = hsdslam::testing::TempDir("ply");
  PointCloud c = TestCloud(3);
  c.normals.pop_back();
  EXPECT_THROW(WritePly(dir / "a.ply", c), std::invalid_argument);
  c = TestCloud(3);
  c.extra["bad name"] = {1, 2, 3};
  EXPECT_THROW(WritePly(dir / "a.ply", c), std::invalid_argument);
  c = TestCloud(3);
  c.extra["x"] = {1, 2, 3};
  EXPECT_THROW(WritePly(dir / "a.ply", c), std::invalid_argument);
  c = TestCloud(3);
  c.extra["radius"].push_back(1);
  EXPECT_THROW(WritePly(dir / "a.ply", c), std::invalid_argument);
  EXPECT_THROW(WritePly("/proc/nonexistent/a.ply", TestCloud(1)), std::exception);
}

TEST(Ply, ReadsAsciiWithDoublesUnknownPropertiesAndFaces) {
  const fs::path file = hsdslam::testing::TempDir("ply") / "ascii.ply";
  WriteText(file,
            "ply\r\nformat ascii 1.0\ncomment from some tool\nobj_info x\n"
            "element face 1\nproperty list uchar int vertex_indices\n"
            "element vertex 3\nproperty double x\nproperty double y\nproperty double z\n"
            "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty uchar alpha\n"
            "property int label\nproperty float intensity\n"
            "property list uchar float junk\n"
            "element camera 1\nproperty float f\n"
            "end_header\n"
            "3 0 1 2\n"
            "0.5 1e-3 -2 255 0 10 128 -7 0.25 2 1.5 2.5\n"
            "\n"
            "1 2 3 1 2 3 4 5 0.5 0\n"
            "4 5 6 9 8 7 6 5 0.75 1 3\n"
            "500\n");
  const PointCloud c = ReadPly(file);
  ASSERT_EQ(c.size(), 3u);
  EXPECT_FLOAT_EQ(c.points[0].y(), 1e-3f);
  EXPECT_EQ(c.points[2], Eigen::Vector3f(4, 5, 6));
  ASSERT_EQ(c.colors.size(), 3u);
  EXPECT_EQ(c.colors[0], (std::array<uint8_t, 3>{255, 0, 10}));
  EXPECT_TRUE(c.normals.empty());
  // Float properties survive as extra fields; the int label, the alpha and the list do not.
  ASSERT_EQ(c.extra.size(), 1u);
  EXPECT_FLOAT_EQ(c.extra.at("intensity")[2], 0.75f);
}

TEST(Ply, ReadsBinaryWithDoublesAndFacesAfterVertices) {
  const fs::path file = hsdslam::testing::TempDir("ply") / "binary.ply";
  std::string s =
      "ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty double x\n"
      "property double y\nproperty double z\nproperty short flags\nproperty float nx\n"
      "property float ny\nproperty float nz\nelement face 2\n"
      "property list uchar uint vertex_indices\nend_header\n";
  for (int i = 0; i < 2; ++i) {
    Append<double>(&s, 1.25 + i);
    Append<double>(&s, -3.0);
    Append<double>(&s, 1e-2);
    Append<int16_t>(&s, -5);
    Append<float>(&s, 0.0f);
    Append<float>(&s, 0.0f);
    Append<float>(&s, 1.0f);
  }
  Append<uint8_t>(&s, 3);
  for (uint32_t k : {0u, 1u, 0u}) Append<uint32_t>(&s, k);
  Append<uint8_t>(&s, 0);
  WriteText(file, s);
  const PointCloud c = ReadPly(file);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_EQ(c.points[1], Eigen::Vector3f(2.25f, -3.0f, 0.01f));
  ASSERT_EQ(c.normals.size(), 2u);
  EXPECT_EQ(c.normals[0], Eigen::Vector3f(0, 0, 1));
  EXPECT_TRUE(c.extra.empty());

  // Truncated inside the face list: an error, not a partial read.
  WriteText(file, s.substr(0, s.size() - 3));
  EXPECT_NE(IoErrorOf([&] { ReadPly(file); }).find("truncated"), std::string::npos);
}

TEST(Ply, MalformedFilesThrowIoError) {
  const fs::path dir = hsdslam::testing::TempDir("ply");
  EXPECT_NE(IoErrorOf([&] { ReadPly(dir / "missing.ply"); }).find("missing.ply"),
            std::string::npos);
  WritePly(dir / "good.ply", TestCloud(10));
  const std::string good = ReadText(dir / "good.ply");
  const fs::path file = dir / "bad.ply";
  auto error_of = [&](const std::string& content) {
    WriteText(file, content);
    return IoErrorOf([&] { ReadPly(file); });
  };
  const std::string header_end = "end_header\n";
  const size_t body = good.find(header_end) + header_end.size();
  EXPECT_NE(error_of(good.substr(0, body + 100)).find("truncated"), std::string::npos);
  EXPECT_NE(error_of(good.substr(0, body - 3)).find("no end_header"), std::string::npos);
  EXPECT_NE(error_of("PLY\n" + good.substr(4)).find("bad.ply:1: not a PLY"), std::string::npos);
  std::string lie = good;
  lie.replace(lie.find("vertex 10"), 9, "vertex 99999999999999");
  EXPECT_NE(error_of(lie).find("declares 99999999999999"), std::string::npos);
  std::string big_endian = good;
  big_endian.replace(big_endian.find("binary_little_endian"), 20, "binary_big_endian");
  EXPECT_NE(error_of(big_endian).find("bad.ply:2: unsupported PLY format"), std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                     "property float y\nend_header\n1 2\n")
                .find("lacks x, y or z"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
                     "property float y\nproperty float z\nend_header\n1 2 3\n1 2 zz\n")
                .find("bad.ply:9: bad value 'zz'"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
                     "property float y\nproperty float z\nend_header\n1 2 3\n")
                .find("file ends inside element 'vertex'"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                     "property float y\nproperty float z\nend_header\n1 2 3 4\n")
                .find("too many values"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                     "property float y\nproperty float z\nend_header\n1 nan 3\n")
                .find("non-finite"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                     "property float y\nproperty float z\nproperty uchar red\n"
                     "property uchar green\nproperty uchar blue\nend_header\n1 2 3 256 0 0\n")
                .find("bad value '256'"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n"
                     "property float y\nproperty float z\nproperty float red\n"
                     "property float green\nproperty float blue\nend_header\n1 2 3 1 0 0\n")
                .find("must be uchar"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement face 0\nend_header\n").find("no vertex"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\n"
                     "end_header\n")
                .find("bad.ply:4: unknown property type"),
            std::string::npos);
  EXPECT_NE(error_of("ply\nelement vertex 0\nend_header\n").find("no format"), std::string::npos);
}

}  // namespace
}  // namespace hsdslam::io
