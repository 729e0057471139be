#include "dense/surfel_map_io.h"

#include <gtest/gtest.h>

#include <fstream>
#include <random>

#include "io/binary_archive.h"
#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::dense {
namespace {

namespace fs = std::filesystem;

std::vector<uint8_t> ReadBytes(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

void WriteBytes(const fs::path& p, const std::vector<uint8_t>& b) {
  std::ofstream(p, std::ios::binary)
      .write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
}

// A map with history: surfels over several blocks, some updated (moved past their block), some
// removed, mixed stable/unstable and active/inactive at time 300.
SurfelMap RandomMap(uint32_t seed, int n) {
  SurfelMapOptions o;
  o.time_window = 100;
  SurfelMap map(o);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> pos(-4.0f, 4.0f), unit(0.0f, 1.0f);
  std::vector<SurfelHandle> handles;
  for (int i = 0; i < n; ++i) {
    Surfel s;
    s.position = {pos(rng), pos(rng), pos(rng)};
    s.normal = Eigen::Vector3f(pos(rng), pos(rng), 1.0f).normalized();
    s.radius = 0.01f + 0.05f * unit(rng);
    s.confidence = 20.0f * unit(rng);
    s.info = 100.0f * unit(rng);
    s.color = {static_cast<uint8_t>(rng()), static_cast<uint8_t>(rng()),
               static_cast<uint8_t>(rng())};
    s.t0 = static_cast<int32_t>(rng() % 300);
    s.t = s.t0 + static_cast<int32_t>(rng() % (301 - s.t0));
    handles.push_back(map.Add(s));
  }
  for (int i = 0; i < n / 4; ++i) {  // updates in place, as fusion does
    Surfel& s = map.Mutable(handles[static_cast<size_t>(i)]);
    s.position += Eigen::Vector3f(0.7f, 0, 0);
    s.confidence += 5.0f;
    map.NoteUpdated(handles[static_cast<size_t>(i)]);
  }
  map.Remove({handles.begin() + n / 2, handles.begin() + n / 2 + n / 10});
  return map;
}

void ExpectSameSurfels(const SurfelMap& a, const SurfelMap& b) {
  ASSERT_EQ(a.size(), b.size());
  ASSERT_EQ(a.NumBlocks(), b.NumBlocks());
  for (uint32_t k = 0; k < a.NumBlocks(); ++k) {
    const auto& x = a.block(k);
    const auto& y = b.block(k);
    ASSERT_EQ(x.surfels.size(), y.surfels.size());
    EXPECT_EQ(x.lo, y.lo);
    EXPECT_EQ(x.hi, y.hi);
    EXPECT_EQ(x.max_t, y.max_t);
    EXPECT_EQ(x.min_t, y.min_t);
    for (size_t i = 0; i < x.surfels.size(); ++i) {
      const Surfel& s = x.surfels[i];
      const Surfel& u = y.surfels[i];
      EXPECT_EQ(s.position, u.position);
      EXPECT_EQ(s.normal, u.normal);
      EXPECT_EQ(s.radius, u.radius);
      EXPECT_EQ(s.confidence, u.confidence);
      EXPECT_EQ(s.info, u.info);
      EXPECT_EQ(s.color, u.color);
      EXPECT_EQ(s.t, u.t);
      EXPECT_EQ(s.t0, u.t0);
    }
  }
  EXPECT_EQ(a.BlockKeys(), b.BlockKeys());
  EXPECT_EQ(a.CountStable(), b.CountStable());
}

TEST(SurfelMapIo, RoundTripKeepsEverythingAndResavesByteIdentical) {
  const fs::path dir = testing::TempDir("rt");
  const SurfelMap map = RandomMap(1, 2000);
  SaveSurfelMap(dir / "surfels.map", map, 300);
  const LoadedSurfelMap loaded = LoadSurfelMap(dir / "surfels.map");
  EXPECT_EQ(loaded.now, 300);
  EXPECT_EQ(loaded.map.options().time_window, 100);
  ExpectSameSurfels(map, loaded.map);
  SaveSurfelMap(dir / "again.map", loaded.map, loaded.now);
  EXPECT_EQ(ReadBytes(dir / "surfels.map"), ReadBytes(dir / "again.map"));
}

TEST(SurfelMapIo, LoadedMapContinuesLikeTheSaved) {
  const fs::path dir = testing::TempDir("cont");
  SurfelMap a = RandomMap(2, 500);
  SaveSurfelMap(dir / "s.map", a, 300);
  SurfelMap b = LoadSurfelMap(dir / "s.map").map;
  const geometry::PinholeCamera cam(64, 48, 50, 50, 32, 24);
  const geometry::SE3 pose(geometry::SO3(), Eigen::Vector3d(0, 0, -6));
  EXPECT_EQ(a.BlocksInView(cam, pose, 0.1f, 20, 300, TimeFilter::kActive),
            b.BlocksInView(cam, pose, 0.1f, 20, 300, TimeFilter::kActive));
  EXPECT_EQ(a.RemoveTimedOutUnstable(330, 50), b.RemoveTimedOutUnstable(330, 50));
  Surfel s;
  s.position = {0.5f, 0.5f, 0.5f};
  EXPECT_EQ(a.Add(s), b.Add(s));
  SaveSurfelMap(dir / "a.map", a, 330);
  SaveSurfelMap(dir / "b.map", b, 330);
  EXPECT_EQ(ReadBytes(dir / "a.map"), ReadBytes(dir / "b.map"));
}

TEST(SurfelMapIo, EmptyMapRoundTrips) {
  const fs::path file = testing::TempDir("empty") / "s.map";
  SaveSurfelMap(file, SurfelMap(), 0);
  EXPECT_EQ(LoadSurfelMap(file).map.size(), 0u);
}

TEST(SurfelMapIo, BadFilesAreErrorsNamingTheFile) {
  const fs::path dir = testing::TempDir("bad");
  EXPECT_THROW(LoadSurfelMap(dir / "missing.map"), io::IoError);
  WriteBytes(dir / "junk.map", std::vector<uint8_t>(64, 'x'));
  try {
    LoadSurfelMap(dir / "junk.map");
    ADD_FAILURE() << "junk loaded";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("junk.map"), std::string::npos) << e.what();
  }
  SaveSurfelMap(dir / "v.map", RandomMap(3, 10), 300);
  std::vector<uint8_t> bytes = ReadBytes(dir / "v.map");
  bytes[8] = 99;  // the version field follows the 8-byte magic
  WriteBytes(dir / "v.map", bytes);
  try {
    LoadSurfelMap(dir / "v.map");
    ADD_FAILURE() << "wrong version loaded";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("version 99"), std::string::npos) << e.what();
  }
}

// Every truncation and every byte flip of a saved file is refused cleanly (the checksum covers
// the payload, the header is checked field by field).
TEST(SurfelMapIo, FuzzedFilesNeverLoadOrCrash) {
  const fs::path dir = testing::TempDir("fuzz");
  SaveSurfelMap(dir / "s.map", RandomMap(4, 60), 300);
  const std::vector<uint8_t> good = ReadBytes(dir / "s.map");
  const fs::path bad = dir / "bad.map";
  std::mt19937 rng(7);
  for (size_t cut = 0; cut < good.size(); cut += 1 + rng() % 13) {
    WriteBytes(bad, {good.begin(), good.begin() + static_cast<long>(cut)});
    EXPECT_THROW(LoadSurfelMap(bad), io::IoError) << "cut at " << cut;
  }
  for (int i = 0; i < 400; ++i) {
    std::vector<uint8_t> b = good;
    b[rng() % b.size()] ^= static_cast<uint8_t>(1 + rng() % 255);
    WriteBytes(bad, b);
    EXPECT_THROW(LoadSurfelMap(bad), io::IoError) << "flip " << i;
  }
}

// Past the checksum (a payload a buggy writer might produce): the decoder alone must still
// refuse or accept cleanly, never read out of bounds or allocate what the bytes cannot hold.
TEST(SurfelMapIo, FuzzedPayloadsDecodeCleanlyOrFail) {
  const std::vector<uint8_t> good = EncodeSurfelMap(RandomMap(5, 40), 300);
  std::mt19937 rng(11);
  int accepted = 0;
  for (int i = 0; i < 2000; ++i) {
    std::vector<uint8_t> b = good;
    const int flips = 1 + static_cast<int>(rng() % 3);
    for (int f = 0; f < flips; ++f) b[rng() % b.size()] ^= static_cast<uint8_t>(1 + rng() % 255);
    if (i % 5 == 0) b.resize(rng() % b.size());
    try {
      const LoadedSurfelMap m = DecodeSurfelMap(b, "payload");
      EXPECT_LE(m.map.size(), good.size() / 48);
      ++accepted;
    } catch (const io::IoError&) {
    }
  }
  // Flipped colours, info and the like decode into valid maps; this is a check that the loop ran.
  EXPECT_GT(accepted, 0);
  EXPECT_LT(accepted, 2000);
}

}  // namespace
}  // namespace hsdslam::dense
