#include "depth/npy.h"

#include <cstdint>
#include <cstring>
#include <fstream>
#include <string>
#include <vector>

#include "io/error.h"

namespace hsdslam::depth {
namespace {

// Value of `key` in the header dict, e.g. 'descr': '<f4' -> <f4 (quotes removed), a tuple
// '(3, 4)' or a bare word (True/False).
std::string HeaderField(const std::string& header, const std::string& key,
                        const std::filesystem::path& file) {
  const std::string quoted = "'" + key + "'";
  size_t pos = header.find(quoted);
  if (pos != std::string::npos) pos = header.find(':', pos + quoted.size());
  if (pos == std::string::npos) throw io::IoError(file, "npy header lacks '" + key + "'");
  pos = header.find_first_not_of(" \t", pos + 1);
  if (pos == std::string::npos) throw io::IoError(file, "npy header ends after '" + key + "'");
  size_t end = std::string::npos;
  if (header[pos] == '\'') {
    end = header.find('\'', pos + 1);
    if (end == std::string::npos) throw io::IoError(file, "npy header: unterminated string");
    return header.substr(pos + 1, end - pos - 1);
  }
  if (header[pos] == '(') {
    end = header.find(')', pos);
    if (end == std::string::npos) throw io::IoError(file, "npy header: unterminated shape");
    return header.substr(pos, end - pos + 1);
  }
  end = header.find_first_of(",}", pos);
  if (end == std::string::npos) throw io::IoError(file, "npy header: malformed '" + key + "'");
  std::string v = header.substr(pos, end - pos);
  while (!v.empty() && v.back() == ' ') v.pop_back();
  return v;
}

std::vector<int64_t> ParseShape(const std::string& tuple, const std::filesystem::path& file) {
  std::vector<int64_t> dims;
  std::string token;
  for (const char c : tuple.substr(1) + ",") {
    if (c == ',' || c == ')') {
      if (!token.empty()) {
        try {
          dims.push_back(std::stoll(token));
        } catch (const std::exception&) {
          throw io::IoError(file, "npy shape is not a tuple of integers: " + tuple);
        }
      }
      token.clear();
    } else if (c != ' ') {
      token.push_back(c);
    }
  }
  return dims;
}

}  // namespace

cv::Mat ReadNpy(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw io::IoError(file, "npy file does not exist or cannot be opened");
  char magic[8];
  in.read(magic, 8);
  if (!in || std::memcmp(magic, "\x93NUMPY", 6) != 0) throw io::IoError(file, "not an npy file");
  const int major = static_cast<unsigned char>(magic[6]);
  uint32_t header_len = 0;
  if (major == 1) {
    unsigned char b[2];
    in.read(reinterpret_cast<char*>(b), 2);
    header_len = b[0] | (b[1] << 8);
  } else if (major == 2 || major == 3) {
    unsigned char b[4];
    in.read(reinterpret_cast<char*>(b), 4);
    header_len = b[0] | (b[1] << 8) | (b[2] << 16) | (static_cast<uint32_t>(b[3]) << 24);
  } else {
    throw io::IoError(file, "unsupported npy version " + std::to_string(major));
  }
  if (!in || header_len > (1u << 20)) throw io::IoError(file, "truncated npy header");
  std::string header(header_len, '\0');
  in.read(header.data(), header_len);
  if (!in) throw io::IoError(file, "truncated npy header");

  const std::string descr = HeaderField(header, "descr", file);
  const bool fortran = HeaderField(header, "fortran_order", file) == "True";
  std::vector<int64_t> shape = ParseShape(HeaderField(header, "shape", file), file);
  // Drop unit axes so that (1,H,W), (H,W,1) and (1,1,H,W) all read as (H,W).
  std::vector<int64_t> dims;
  for (const int64_t d : shape) {
    if (d != 1) dims.push_back(d);
  }
  while (dims.size() < 2 && shape.size() >= 2) dims.insert(dims.begin(), 1);
  if (dims.size() != 2) {
    throw io::IoError(file, "npy array must be 2-D (H, W) after dropping unit axes, has " +
                                std::to_string(shape.size()) + " axes");
  }
  const int64_t rows = dims[0], cols = dims[1];
  if (rows <= 0 || cols <= 0 || rows * cols > (int64_t{1} << 28)) {
    throw io::IoError(file, "npy array has an unusable size");
  }
  int elem = 0, cv_type = 0;
  if (descr == "<f4" || descr == "=f4" || descr == "|f4") {
    elem = 4;
    cv_type = CV_32F;
  } else if (descr == "<f8" || descr == "=f8") {
    elem = 8;
    cv_type = CV_64F;
  } else if (descr == "<u2" || descr == "=u2") {
    elem = 2;
    cv_type = CV_16U;
  } else {
    throw io::IoError(file, "npy dtype '" + descr + "' is not supported (float32, float64, uint16)");
  }
  // Fortran order stores the transpose contiguously.
  const int mat_rows = static_cast<int>(fortran ? cols : rows);
  const int mat_cols = static_cast<int>(fortran ? rows : cols);
  cv::Mat raw(mat_rows, mat_cols, cv_type);
  in.read(reinterpret_cast<char*>(raw.data), static_cast<std::streamsize>(rows * cols * elem));
  if (!in) throw io::IoError(file, "npy data is shorter than its shape says");
  if (fortran) raw = raw.t();
  cv::Mat out;
  raw.convertTo(out, CV_32F);
  return out;
}

void WriteNpy(const std::filesystem::path& file, const cv::Mat& m) {
  if (m.type() != CV_32FC1) throw io::IoError(file, "npy writer takes CV_32FC1 only");
  std::string header = "{'descr': '<f4', 'fortran_order': False, 'shape': (" +
                       std::to_string(m.rows) + ", " + std::to_string(m.cols) + "), }";
  // Pad so that magic + length + header is a multiple of 64, ending in a newline.
  const size_t total = 10 + header.size() + 1;
  header.append((64 - total % 64) % 64, ' ');
  header.push_back('\n');
  std::ofstream out(file, std::ios::binary);
  if (!out) throw io::IoError(file, "cannot write npy file");
  out.write("\x93NUMPY\x01\x00", 8);
  const uint16_t len = static_cast<uint16_t>(header.size());
  const char len_bytes[2] = {static_cast<char>(len & 0xff), static_cast<char>(len >> 8)};
  out.write(len_bytes, 2);
  out.write(header.data(), static_cast<std::streamsize>(header.size()));
  const cv::Mat c = m.isContinuous() ? m : m.clone();
  out.write(reinterpret_cast<const char*>(c.data), static_cast<std::streamsize>(c.total() * 4));
  if (!out) throw io::IoError(file, "cannot write npy file");
}

}  // namespace hsdslam::depth
