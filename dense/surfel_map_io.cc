#include "dense/surfel_map_io.h"

#include <stdexcept>
#include <string>

#include "io/binary_archive.h"

namespace hsdslam::dense {

namespace {

constexpr io::Magic kMagic{'H', 'S', 'D', 'S', 'U', 'R', 'F', '1'};
constexpr size_t kSurfelBytes = 48;
constexpr size_t kBlockHeaderBytes = 8 + 24 + 8 + 8;
constexpr uint8_t kActiveBit = 1, kStableBit = 2;

void PutVec(io::ByteWriter& w, const Eigen::Vector3f& v) {
  for (int i = 0; i < 3; ++i) w.Put<float>(v[i]);
}

Eigen::Vector3f GetVec(io::ByteReader& r) {
  Eigen::Vector3f v;
  for (int i = 0; i < 3; ++i) v[i] = r.Get<float>();
  return v;
}

void PutSurfel(io::ByteWriter& w, const SurfelMap& map, const Surfel& s, int32_t now) {
  PutVec(w, s.position);
  PutVec(w, s.normal);
  w.Put<float>(s.radius);
  w.Put<float>(s.confidence);
  w.Put<float>(s.info);
  w.PutBytes(s.color.data(), 3);
  const uint8_t state =
      (map.IsActive(s, now) ? kActiveBit : 0) | (map.IsStable(s) ? kStableBit : 0);
  w.Put<uint8_t>(state);
  w.Put<int32_t>(s.t);
  w.Put<int32_t>(s.t0);
}

Surfel GetSurfel(io::ByteReader& r, const SurfelMap& map, int32_t now) {
  Surfel s;
  s.position = GetVec(r);
  s.normal = GetVec(r);
  s.radius = r.Get<float>();
  s.confidence = r.Get<float>();
  s.info = r.Get<float>();
  r.GetBytes(s.color.data(), 3);
  const auto state = r.Get<uint8_t>();
  s.t = r.Get<int32_t>();
  s.t0 = r.Get<int32_t>();
  const uint8_t expected =
      (map.IsActive(s, now) ? kActiveBit : 0) | (map.IsStable(s) ? kStableBit : 0);
  if (state != expected) r.Fail("surfel state does not match its times and confidence");
  return s;
}

SurfelMapOptions GetOptions(io::ByteReader& r) {
  SurfelMapOptions o;
  o.block_size_m = r.Get<float>();
  o.c_stable = r.Get<float>();
  o.time_window = r.Get<int32_t>();
  try {
    o.Check();
  } catch (const std::invalid_argument& e) {
    r.Fail(e.what());
  }
  return o;
}

}  // namespace

std::vector<uint8_t> EncodeSurfelMap(const SurfelMap& map, int32_t now) {
  io::ByteWriter w;
  w.Put<float>(map.options().block_size_m);
  w.Put<float>(map.options().c_stable);
  w.Put<int32_t>(map.options().time_window);
  w.Put<int32_t>(now);
  w.Put<uint64_t>(map.size());
  w.Put<uint64_t>(map.NumBlocks());
  const std::vector<uint64_t> keys = map.BlockKeys();
  for (uint32_t b = 0; b < map.NumBlocks(); ++b) {
    const SurfelMap::Block& block = map.block(b);
    w.Put<uint64_t>(keys[b]);
    PutVec(w, block.lo);
    PutVec(w, block.hi);
    w.Put<int32_t>(block.max_t);
    w.Put<int32_t>(block.min_t);
    w.Put<uint64_t>(block.surfels.size());
    for (const Surfel& s : block.surfels) PutSurfel(w, map, s, now);
  }
  return w.Take();
}

LoadedSurfelMap DecodeSurfelMap(const std::vector<uint8_t>& payload,
                                const std::filesystem::path& file) {
  io::ByteReader r(payload, file);
  const SurfelMapOptions options = GetOptions(r);
  const SurfelMap probe(options);  // for IsActive/IsStable while reading
  const auto now = r.Get<int32_t>();
  const uint64_t total = r.GetCount(kSurfelBytes, "surfel");
  const uint64_t num_blocks = r.GetCount(kBlockHeaderBytes, "block");
  std::vector<SurfelMap::Block> blocks(num_blocks);
  std::vector<uint64_t> keys(num_blocks);
  uint64_t read = 0;
  for (uint64_t b = 0; b < num_blocks; ++b) {
    keys[b] = r.Get<uint64_t>();
    blocks[b].lo = GetVec(r);
    blocks[b].hi = GetVec(r);
    blocks[b].max_t = r.Get<int32_t>();
    blocks[b].min_t = r.Get<int32_t>();
    const uint64_t n = r.GetCount(kSurfelBytes, "surfel");
    blocks[b].surfels.reserve(n);
    for (uint64_t i = 0; i < n; ++i) blocks[b].surfels.push_back(GetSurfel(r, probe, now));
    read += n;
  }
  r.ExpectEnd();
  if (read != total) {
    r.Fail("header counts " + std::to_string(total) + " surfels, blocks hold " +
           std::to_string(read));
  }
  try {
    return {SurfelMap::FromBlocks(options, std::move(blocks), keys), now};
  } catch (const std::invalid_argument& e) {
    r.Fail(e.what());
  }
}

void SaveSurfelMap(const std::filesystem::path& file, const SurfelMap& map, int32_t now) {
  io::WriteArchive(file, kMagic, kSurfelMapVersion, EncodeSurfelMap(map, now));
}

LoadedSurfelMap LoadSurfelMap(const std::filesystem::path& file) {
  return DecodeSurfelMap(io::ReadArchive(file, kMagic, kSurfelMapVersion), file);
}

}  // namespace hsdslam::dense
