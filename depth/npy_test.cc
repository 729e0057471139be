#include "depth/npy.h"

#include <fstream>
#include <string>

#include <gtest/gtest.h>

#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::depth {
namespace {

// Writes a hand-made .npy file with the given header dict and payload.
void WriteRawNpy(const std::filesystem::path& file, const std::string& dict,
                 const std::string& payload) {
  std::string header = dict;
  const size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header.push_back('\n');
  std::ofstream out(file, std::ios::binary);
  out.write("\x93NUMPY\x01\x00", 8);
  const char len[2] = {static_cast<char>(header.size() & 0xff),
                       static_cast<char>(header.size() >> 8)};
  out.write(len, 2);
  out << header << payload;
}

TEST(Npy, RoundTrip) {
  const auto dir = testing::TempDir("npy");
  cv::Mat m(3, 5, CV_32F);
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 5; ++c) m.at<float>(r, c) = 0.5f * r + 10.0f * c;
  WriteNpy(dir / "a.npy", m);
  const cv::Mat back = ReadNpy(dir / "a.npy");
  ASSERT_EQ(back.size(), m.size());
  EXPECT_EQ(cv::norm(back, m, cv::NORM_INF), 0.0);
}

TEST(Npy, FortranOrderFloat64AndUnitAxes) {
  const auto dir = testing::TempDir("npy");
  // Column-major 2x3 [[1,2,3],[4,5,6]] stored as 1,4,2,5,3,6, with a leading unit axis.
  const double v[6] = {1, 4, 2, 5, 3, 6};
  WriteRawNpy(dir / "f.npy", "{'descr': '<f8', 'fortran_order': True, 'shape': (1, 2, 3), }",
              std::string(reinterpret_cast<const char*>(v), sizeof(v)));
  const cv::Mat m = ReadNpy(dir / "f.npy");
  ASSERT_EQ(m.rows, 2);
  ASSERT_EQ(m.cols, 3);
  EXPECT_FLOAT_EQ(m.at<float>(0, 2), 3.0f);
  EXPECT_FLOAT_EQ(m.at<float>(1, 0), 4.0f);
}

TEST(Npy, BadInputNamesTheFile) {
  const auto dir = testing::TempDir("npy");
  try {
    ReadNpy(dir / "missing.npy");
    FAIL() << "no throw";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("missing.npy"), std::string::npos);
  }
  std::ofstream(dir / "junk.npy") << "not numpy at all";
  EXPECT_THROW(ReadNpy(dir / "junk.npy"), io::IoError);
  WriteRawNpy(dir / "short.npy", "{'descr': '<f4', 'fortran_order': False, 'shape': (4, 4), }",
              std::string(12, '\0'));
  EXPECT_THROW(ReadNpy(dir / "short.npy"), io::IoError);
  WriteRawNpy(dir / "int.npy", "{'descr': '<i8', 'fortran_order': False, 'shape': (1, 1), }",
              std::string(8, '\0'));
  EXPECT_THROW(ReadNpy(dir / "int.npy"), io::IoError);
  WriteRawNpy(dir / "rgb.npy", "{'descr': '<f4', 'fortran_order': False, 'shape': (2, 2, 3), }",
              std::string(48, '\0'));
  EXPECT_THROW(ReadNpy(dir / "rgb.npy"), io::IoError);
}

}  // namespace
}  // namespace hsdslam::depth
