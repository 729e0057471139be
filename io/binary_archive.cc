#include "io/binary_archive.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <fstream>
#include <system_error>

namespace hsdslam::io {

namespace {

// magic, version, payload size; the checksum follows the payload.
constexpr size_t kHeaderBytes = sizeof(Magic) + sizeof(uint32_t) + sizeof(uint64_t);
constexpr size_t kChecksumBytes = sizeof(uint64_t);

void WriteAll(int fd, const uint8_t* data, size_t size, const std::filesystem::path& path) {
  while (size > 0) {
    const ssize_t n = ::write(fd, data, size);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) throw IoError(path, "cannot write: " + std::generic_category().message(errno));
    data += n;
    size -= static_cast<size_t>(n);
  }
}

std::string MagicText(const Magic& m) { return std::string(m.data(), m.size()); }

}  // namespace

uint64_t Fnv1a64(const uint8_t* data, size_t size) {
  uint64_t h = 14695981039346656037ull;
  for (size_t i = 0; i < size; ++i) {
    h ^= data[i];
    h *= 1099511628211ull;
  }
  return h;
}

void ByteWriter::PutBytes(const void* data, size_t size) {
  const auto* p = static_cast<const uint8_t*>(data);
  if (size > 0) bytes_.insert(bytes_.end(), p, p + size);
}

const uint8_t* ByteReader::Take(size_t size) {
  if (size > remaining()) {
    Fail("truncated: needs " + std::to_string(size) + " bytes at offset " + std::to_string(pos_) +
         ", " + std::to_string(remaining()) + " left");
  }
  const uint8_t* p = bytes_.data() + pos_;
  pos_ += size;
  return p;
}

uint64_t ByteReader::GetCount(size_t min_record_bytes, const char* what, uint64_t max_count) {
  const auto count = Get<uint64_t>();
  if (count > max_count) {
    Fail(std::string("implausible ") + what + " count " + std::to_string(count));
  }
  if (min_record_bytes > 0 && count > remaining() / min_record_bytes) {
    Fail(std::string(what) + " count " + std::to_string(count) + " does not fit in the " +
         std::to_string(remaining()) + " bytes left");
  }
  return count;
}

void PutPose(ByteWriter& w, const geometry::SE3& T) {
  const Eigen::Vector4d q = T.Rotation().Quaternion().coeffs();
  for (int i = 0; i < 4; ++i) w.Put<double>(q[i]);
  for (int i = 0; i < 3; ++i) w.Put<double>(T.Translation()[i]);
}

geometry::SE3 GetPose(ByteReader& r) {
  Eigen::Vector4d q;
  Eigen::Vector3d t;
  for (int i = 0; i < 4; ++i) q[i] = r.Get<double>();
  if (!q.allFinite()) r.Fail("non-finite vector");
  if (std::abs(q.norm() - 1.0) > 1e-9) r.Fail("pose rotation is not a unit quaternion");
  for (int i = 0; i < 3; ++i) t[i] = r.Get<double>();
  if (!t.allFinite()) r.Fail("non-finite vector");
  return {geometry::SO3::FromUnitQuaternion(Eigen::Quaterniond(q)), t};
}

void ByteReader::ExpectEnd() const {
  if (remaining() != 0) Fail(std::to_string(remaining()) + " unexpected bytes after the data");
}

void ByteReader::Fail(const std::string& what) const { throw IoError(file_, what); }

void WriteArchive(const std::filesystem::path& path, const Magic& magic, uint32_t version,
                  const std::vector<uint8_t>& payload) {
  ByteWriter header;
  header.PutBytes(magic.data(), magic.size());
  header.Put<uint32_t>(version);
  header.Put<uint64_t>(payload.size());
  const uint64_t checksum = Fnv1a64(payload.data(), payload.size());
  std::filesystem::path tmp = path;
  tmp += ".tmp";
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
  if (fd < 0) throw IoError(tmp, "cannot create: " + std::generic_category().message(errno));
  try {
    WriteAll(fd, header.bytes().data(), header.bytes().size(), tmp);
    WriteAll(fd, payload.data(), payload.size(), tmp);
    WriteAll(fd, reinterpret_cast<const uint8_t*>(&checksum), sizeof(checksum), tmp);
    if (::fsync(fd) != 0) throw IoError(tmp, "fsync: " + std::generic_category().message(errno));
  } catch (...) {
    ::close(fd);
    std::filesystem::remove(tmp);
    throw;
  }
  if (::close(fd) != 0) throw IoError(tmp, "close: " + std::generic_category().message(errno));
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) throw IoError(path, "cannot replace with " + tmp.string() + ": " + ec.message());
}

std::vector<uint8_t> ReadArchive(const std::filesystem::path& path, const Magic& magic,
                                 uint32_t version) {
  std::error_code ec;
  const uintmax_t file_size = std::filesystem::file_size(path, ec);
  if (ec) throw IoError(path, "cannot read: " + ec.message());
  if (file_size < kHeaderBytes + kChecksumBytes) {
    throw IoError(path, "truncated: " + std::to_string(file_size) + " bytes is no map file");
  }
  std::ifstream in(path, std::ios::binary);
  std::vector<uint8_t> header(kHeaderBytes);
  if (!in.read(reinterpret_cast<char*>(header.data()), kHeaderBytes)) {
    throw IoError(path, "cannot read the header");
  }
  ByteReader r(header, path);
  Magic got;
  r.GetBytes(got.data(), got.size());
  if (got != magic) throw IoError(path, "not a " + MagicText(magic) + " file (wrong magic)");
  const auto file_version = r.Get<uint32_t>();
  if (file_version != version) {
    throw IoError(path, "version " + std::to_string(file_version) + ", this build reads " +
                            std::to_string(version));
  }
  const auto size = r.Get<uint64_t>();
  if (size != file_size - kHeaderBytes - kChecksumBytes) {
    throw IoError(path, "truncated or padded: header says " + std::to_string(size) +
                            " payload bytes, the file holds " +
                            std::to_string(file_size - kHeaderBytes - kChecksumBytes));
  }
  std::vector<uint8_t> payload(size);
  uint64_t checksum = 0;
  if (!in.read(reinterpret_cast<char*>(payload.data()), static_cast<std::streamsize>(size)) ||
      !in.read(reinterpret_cast<char*>(&checksum), sizeof(checksum))) {
    throw IoError(path, "cannot read the payload");
  }
  if (checksum != Fnv1a64(payload.data(), payload.size())) {
    throw IoError(path, "checksum mismatch (corrupt file)");
  }
  return payload;
}

}  // namespace hsdslam::io
