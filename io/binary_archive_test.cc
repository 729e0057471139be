#include "io/binary_archive.h"

#include <gtest/gtest.h>

#include <fstream>

#include "tests/testing.h"

namespace hsdslam::io {
namespace {

using hsdslam::testing::IoErrorOf;

namespace fs = std::filesystem;
constexpr Magic kMagic{'T', 'E', 'S', 'T', 'M', 'A', 'P', '1'};

std::vector<uint8_t> ReadBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void WriteBytes(const fs::path& p, const std::vector<uint8_t>& b) {
  std::ofstream(p, std::ios::binary)
      .write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

TEST(Fnv1a64, KnownValues) {
  // Published FNV-1a 64 test vectors: "" and "a".
  EXPECT_EQ(Fnv1a64(nullptr, 0), 0xcbf29ce484222325ull);
  const uint8_t a = 'a';
  EXPECT_EQ(Fnv1a64(&a, 1), 0xaf63dc4c8601ec8cull);
}

TEST(ByteReader, ReadsBackWhatWasWrittenAndStopsAtTheEnd) {
  ByteWriter w;
  w.Put<uint32_t>(7);
  w.Put<double>(-2.5);
  w.Put<uint8_t>(9);
  ByteReader r(w.bytes(), "mem");
  EXPECT_EQ(r.Get<uint32_t>(), 7u);
  EXPECT_EQ(r.Get<double>(), -2.5);
  EXPECT_EQ(r.Get<uint8_t>(), 9);
  r.ExpectEnd();
  EXPECT_NE(IoErrorOf([&] { r.Get<uint8_t>(); }).find("mem: truncated"), std::string::npos);
}

TEST(ByteReader, RejectsCountsLargerThanTheBytesLeft) {
  ByteWriter w;
  w.Put<uint64_t>(1ull << 60);
  w.Put<uint32_t>(0);
  ByteReader r(w.bytes(), "mem");
  EXPECT_NE(IoErrorOf([&] { r.GetCount(4, "surfel"); }).find("does not fit"), std::string::npos);
}

TEST(Archive, RoundTripAndClearErrors) {
  const fs::path dir = testing::TempDir("archive");
  const fs::path file = dir / "a.map";
  const std::vector<uint8_t> payload{1, 2, 3, 4, 5};
  WriteArchive(file, kMagic, 3, payload);
  EXPECT_FALSE(fs::exists(dir / "a.map.tmp"));
  EXPECT_EQ(ReadArchive(file, kMagic, 3), payload);

  EXPECT_NE(IoErrorOf([&] { ReadArchive(file, kMagic, 4); }).find("version 3"), std::string::npos);
  constexpr Magic other{'O', 'T', 'H', 'E', 'R', 'M', 'A', 'P'};
  EXPECT_NE(IoErrorOf([&] { ReadArchive(file, other, 3); }).find("wrong magic"), std::string::npos);
  EXPECT_NE(IoErrorOf([&] { ReadArchive(dir / "none.map", kMagic, 3); }).find("none.map"),
            std::string::npos);

  std::vector<uint8_t> bytes = ReadBytes(file);
  bytes[bytes.size() - 10] ^= 0x40;  // inside the payload
  WriteBytes(file, bytes);
  EXPECT_NE(IoErrorOf([&] { ReadArchive(file, kMagic, 3); }).find("checksum"), std::string::npos);
  bytes.pop_back();
  WriteBytes(file, bytes);
  EXPECT_NE(IoErrorOf([&] { ReadArchive(file, kMagic, 3); }).find("truncated"), std::string::npos);
}

TEST(Archive, SavingReplacesThePreviousFileWhole) {
  const fs::path file = testing::TempDir("replace") / "a.map";
  WriteArchive(file, kMagic, 1, std::vector<uint8_t>(100, 7));
  WriteArchive(file, kMagic, 1, {9});
  EXPECT_EQ(ReadArchive(file, kMagic, 1), std::vector<uint8_t>{9});
}

}  // namespace
}  // namespace hsdslam::io
