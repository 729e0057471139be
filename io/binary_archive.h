// A small versioned binary container for saved maps: magic, version, payload size, payload and an
// FNV-1a 64 checksum of the payload. Writers append little-endian values to a buffer; readers check
// every read against the bytes left, so a truncated or corrupt file is an IoError naming the file,
// never an out-of-bounds read or a huge allocation. Saving is atomic (FILE.tmp, fsync, rename).
#pragma once

#include <array>
#include <bit>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <string>
#include <type_traits>
#include <vector>

#include "geometry/se3.h"
#include "io/error.h"

namespace hsdslam::io {

static_assert(std::endian::native == std::endian::little, "map files are little-endian");

// FNV-1a, 64 bits (offset basis 14695981039346656037, prime 1099511628211).
uint64_t Fnv1a64(const uint8_t* data, size_t size);

class ByteWriter {
 public:
  template <typename T>
  void Put(T value) {
    static_assert(std::is_arithmetic_v<T>);
    // Byte by byte: with resize + memcpy or insert, GCC 12 at -O3 warns (falsely) that the
    // vector is written past its end (-Wstringop-overflow).
    const auto bytes = std::bit_cast<std::array<uint8_t, sizeof(T)>>(value);
    for (const uint8_t b : bytes) bytes_.push_back(b);
  }
  void PutBytes(const void* data, size_t size);
  const std::vector<uint8_t>& bytes() const { return bytes_; }
  std::vector<uint8_t> Take() { return std::move(bytes_); }

 private:
  std::vector<uint8_t> bytes_;
};

class ByteReader {
 public:
  // `file` only names the source in error messages.
  ByteReader(const std::vector<uint8_t>& bytes, std::filesystem::path file)
      : bytes_(bytes), file_(std::move(file)) {}

  template <typename T>
  T Get() {
    static_assert(std::is_arithmetic_v<T>);
    T value;
    std::memcpy(&value, Take(sizeof(T)), sizeof(T));
    return value;
  }
  void GetBytes(void* out, size_t size) { std::memcpy(out, Take(size), size); }
  // A count of records of at least `min_record_bytes` each; throws when the bytes left cannot
  // hold them (so callers may reserve `count` safely) or when it exceeds `max_count`.
  uint64_t GetCount(size_t min_record_bytes, const char* what, uint64_t max_count = UINT64_MAX);
  size_t remaining() const { return bytes_.size() - pos_; }
  size_t position() const { return pos_; }
  // Throws unless every byte was read.
  void ExpectEnd() const;
  [[noreturn]] void Fail(const std::string& what) const;

 private:
  const uint8_t* Take(size_t size);

  const std::vector<uint8_t>& bytes_;
  std::filesystem::path file_;
  size_t pos_ = 0;
};

// A pose as 7 f64: the unit quaternion (x, y, z, w), then the translation. GetPose fails (IoError)
// on non-finite values or a quaternion that is not of unit length.
void PutPose(ByteWriter& w, const geometry::SE3& T);
geometry::SE3 GetPose(ByteReader& r);

using Magic = std::array<char, 8>;

// Writes header + payload + checksum to `path` atomically: `path`.tmp is written, flushed to disk
// and renamed over `path`, so an interrupted save leaves the previous file intact.
void WriteArchive(const std::filesystem::path& path, const Magic& magic, uint32_t version,
                  const std::vector<uint8_t>& payload);

// Reads and checks an archive written by WriteArchive; returns its payload. Throws IoError naming
// the file when it is missing, of another kind (magic), of another version, truncated or corrupt.
std::vector<uint8_t> ReadArchive(const std::filesystem::path& path, const Magic& magic,
                                 uint32_t version);

}  // namespace hsdslam::io
