#include "io/ply.h"

#include <algorithm>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <optional>
#include <sstream>
#include <stdexcept>

#include "io/error.h"

namespace hsdslam::io {

namespace {

namespace fs = std::filesystem;

enum class PlyType { kInt8, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64 };

std::optional<PlyType> ParseType(const std::string& name) {
  if (name == "char" || name == "int8") return PlyType::kInt8;
  if (name == "uchar" || name == "uint8") return PlyType::kUint8;
  if (name == "short" || name == "int16") return PlyType::kInt16;
  if (name == "ushort" || name == "uint16") return PlyType::kUint16;
  if (name == "int" || name == "int32") return PlyType::kInt32;
  if (name == "uint" || name == "uint32") return PlyType::kUint32;
  if (name == "float" || name == "float32") return PlyType::kFloat32;
  if (name == "double" || name == "float64") return PlyType::kFloat64;
  return std::nullopt;
}

size_t TypeSize(PlyType t) {
  switch (t) {
    case PlyType::kInt8:
    case PlyType::kUint8:
      return 1;
    case PlyType::kInt16:
    case PlyType::kUint16:
      return 2;
    case PlyType::kInt32:
    case PlyType::kUint32:
    case PlyType::kFloat32:
      return 4;
    case PlyType::kFloat64:
      return 8;
  }
  return 0;
}

bool IsFloatType(PlyType t) { return t == PlyType::kFloat32 || t == PlyType::kFloat64; }

struct Property {
  std::string name;
  PlyType type = PlyType::kFloat32;  // the item type for lists
  bool is_list = false;
  PlyType count_type = PlyType::kUint8;
};

struct Element {
  std::string name;
  uint64_t count = 0;
  std::vector<Property> props;
};

struct Header {
  bool ascii = false;
  std::vector<Element> elements;
  size_t data_offset = 0;  // first byte after "end_header\n"
  size_t lines = 0;        // header lines, so ASCII errors can name the file's line
};

template <typename T>
T LoadLittleEndian(const char* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  if constexpr (std::endian::native == std::endian::big && sizeof(T) > 1) {
    auto* bytes = reinterpret_cast<unsigned char*>(&v);
    std::reverse(bytes, bytes + sizeof(T));
  }
  return v;
}

template <typename T>
void StoreLittleEndian(T v, char* p) {
  if constexpr (std::endian::native == std::endian::big && sizeof(T) > 1) {
    auto* bytes = reinterpret_cast<unsigned char*>(&v);
    std::reverse(bytes, bytes + sizeof(T));
  }
  std::memcpy(p, &v, sizeof(T));
}

double LoadScalar(PlyType t, const char* p) {
  switch (t) {
    case PlyType::kInt8:
      return LoadLittleEndian<int8_t>(p);
    case PlyType::kUint8:
      return LoadLittleEndian<uint8_t>(p);
    case PlyType::kInt16:
      return LoadLittleEndian<int16_t>(p);
    case PlyType::kUint16:
      return LoadLittleEndian<uint16_t>(p);
    case PlyType::kInt32:
      return LoadLittleEndian<int32_t>(p);
    case PlyType::kUint32:
      return LoadLittleEndian<uint32_t>(p);
    case PlyType::kFloat32:
      return LoadLittleEndian<float>(p);
    case PlyType::kFloat64:
      return LoadLittleEndian<double>(p);
  }
  return 0.0;
}

std::vector<std::string> Tokens(const std::string& line) {
  std::istringstream ss(line);
  return {std::istream_iterator<std::string>(ss), std::istream_iterator<std::string>()};
}

Header ParseHeader(const std::string& data, const fs::path& file) {
  Header h;
  size_t pos = 0;
  bool have_format = false;
  while (true) {
    const size_t eol = data.find('\n', pos);
    if (eol == std::string::npos) throw IoError(file, "PLY header has no end_header line");
    std::string line = data.substr(pos, eol - pos);
    if (!line.empty() && line.back() == '\r') line.pop_back();
    pos = eol + 1;
    ++h.lines;
    if (h.lines == 1) {
      if (line != "ply") throw IoError(file, 1, "not a PLY file (first line is not 'ply')");
      continue;
    }
    const std::vector<std::string> t = Tokens(line);
    if (t.empty() || t[0] == "comment" || t[0] == "obj_info") continue;
    if (t[0] == "end_header") break;
    if (t[0] == "format") {
      if (t.size() != 3) throw IoError(file, h.lines, "malformed format line");
      if (t[1] == "ascii") {
        h.ascii = true;
      } else if (t[1] != "binary_little_endian") {
        throw IoError(file, h.lines, "unsupported PLY format '" + t[1] +
                                         "' (ascii and binary_little_endian are read)");
      }
      have_format = true;
    } else if (t[0] == "element") {
      Element e;
      if (t.size() != 3) throw IoError(file, h.lines, "malformed element line");
      e.name = t[1];
      const auto [ptr, ec] = std::from_chars(t[2].data(), t[2].data() + t[2].size(), e.count);
      if (ec != std::errc() || ptr != t[2].data() + t[2].size()) {
        throw IoError(file, h.lines, "element count is not a number: '" + t[2] + "'");
      }
      h.elements.push_back(std::move(e));
    } else if (t[0] == "property") {
      if (h.elements.empty()) throw IoError(file, h.lines, "property before any element");
      Property p;
      if (t.size() == 5 && t[1] == "list") {
        const auto count_type = ParseType(t[2]);
        const auto item_type = ParseType(t[3]);
        if (!count_type || !item_type) throw IoError(file, h.lines, "unknown list property type");
        if (IsFloatType(*count_type)) throw IoError(file, h.lines, "list count must be integral");
        p.is_list = true;
        p.count_type = *count_type;
        p.type = *item_type;
        p.name = t[4];
      } else if (t.size() == 3) {
        const auto type = ParseType(t[1]);
        if (!type) throw IoError(file, h.lines, "unknown property type '" + t[1] + "'");
        p.type = *type;
        p.name = t[2];
      } else {
        throw IoError(file, h.lines, "malformed property line");
      }
      h.elements.back().props.push_back(std::move(p));
    } else {
      throw IoError(file, h.lines, "unknown PLY header keyword '" + t[0] + "'");
    }
  }
  if (!have_format) throw IoError(file, "PLY header has no format line");
  h.data_offset = pos;
  return h;
}

// Where each known vertex field lives in the property list (-1 = absent).
struct VertexLayout {
  int x = -1, y = -1, z = -1, nx = -1, ny = -1, nz = -1, r = -1, g = -1, b = -1;
  std::vector<std::pair<int, std::string>> extra;  // float properties kept by name
};

VertexLayout LayoutOf(const Element& vertex, const fs::path& file) {
  VertexLayout l;
  for (int i = 0; i < static_cast<int>(vertex.props.size()); ++i) {
    const Property& p = vertex.props[i];
    if (p.is_list) continue;
    int* slot = nullptr;
    if (p.name == "x") slot = &l.x;
    if (p.name == "y") slot = &l.y;
    if (p.name == "z") slot = &l.z;
    if (p.name == "nx") slot = &l.nx;
    if (p.name == "ny") slot = &l.ny;
    if (p.name == "nz") slot = &l.nz;
    if (p.name == "red") slot = &l.r;
    if (p.name == "green") slot = &l.g;
    if (p.name == "blue") slot = &l.b;
    if (slot != nullptr) {
      if (*slot >= 0) throw IoError(file, "vertex property '" + p.name + "' appears twice");
      *slot = i;
    } else if (IsFloatType(p.type)) {
      for (const auto& [k, name] : l.extra) {
        if (name == p.name) throw IoError(file, "vertex property '" + p.name + "' appears twice");
      }
      l.extra.emplace_back(i, p.name);
    }
  }
  if (l.x < 0 || l.y < 0 || l.z < 0) throw IoError(file, "vertex element lacks x, y or z");
  const bool some_normal = l.nx >= 0 || l.ny >= 0 || l.nz >= 0;
  if (some_normal && (l.nx < 0 || l.ny < 0 || l.nz < 0)) {
    throw IoError(file, "vertex element has only some of nx, ny, nz");
  }
  const bool some_color = l.r >= 0 || l.g >= 0 || l.b >= 0;
  if (some_color && (l.r < 0 || l.g < 0 || l.b < 0)) {
    throw IoError(file, "vertex element has only some of red, green, blue");
  }
  if (some_color) {
    for (int i : {l.r, l.g, l.b}) {
      if (vertex.props[i].type != PlyType::kUint8) {
        throw IoError(file, "colour property '" + vertex.props[i].name + "' must be uchar");
      }
    }
  }
  return l;
}

// Out-of-range doubles become infinities explicitly (a plain cast would be undefined).
float NarrowToFloat(double v) {
  constexpr double kMax = std::numeric_limits<float>::max();
  if (v > kMax) return std::numeric_limits<float>::infinity();
  if (v < -kMax) return -std::numeric_limits<float>::infinity();
  return static_cast<float>(v);
}

// Appends one vertex from its property values (list properties hold NaN, unused).
void StoreVertex(const std::vector<double>& v, const VertexLayout& l, size_t index,
                 const fs::path& file, PointCloud* cloud) {
  const Eigen::Vector3f p(NarrowToFloat(v[l.x]), NarrowToFloat(v[l.y]), NarrowToFloat(v[l.z]));
  if (!p.allFinite()) {
    throw IoError(file, "vertex " + std::to_string(index) + " has non-finite coordinates");
  }
  cloud->points.push_back(p);
  if (l.nx >= 0) {
    cloud->normals.emplace_back(NarrowToFloat(v[l.nx]), NarrowToFloat(v[l.ny]),
                                NarrowToFloat(v[l.nz]));
  }
  if (l.r >= 0) {
    cloud->colors.push_back({static_cast<uint8_t>(v[l.r]), static_cast<uint8_t>(v[l.g]),
                             static_cast<uint8_t>(v[l.b])});
  }
  for (const auto& [i, name] : l.extra) cloud->extra[name].push_back(NarrowToFloat(v[i]));
}

void ReadBinary(const std::string& data, const Header& h, const fs::path& file,
                PointCloud* cloud) {
  size_t pos = h.data_offset;
  auto need = [&](size_t bytes, const std::string& what) {
    if (data.size() - pos < bytes) throw IoError(file, "file is truncated inside " + what);
  };
  bool seen_vertex = false;
  for (const Element& e : h.elements) {
    const bool is_vertex = e.name == "vertex" && !seen_vertex;
    size_t min_stride = 0;
    for (const Property& p : e.props) min_stride += TypeSize(p.is_list ? p.count_type : p.type);
    // Rejects absurd counts before anything is allocated for them.
    if (min_stride > 0 && e.count > (data.size() - pos) / min_stride) {
      throw IoError(file, "file is truncated: element '" + e.name + "' declares " +
                              std::to_string(e.count) + " entries");
    }
    std::optional<VertexLayout> layout;
    if (is_vertex) {
      seen_vertex = true;
      layout = LayoutOf(e, file);
      for (const auto& [k, name] : layout->extra) cloud->extra[name];  // present even when empty
      cloud->points.reserve(e.count);
    }
    if (e.props.empty()) continue;  // occupies no bytes, however many entries it claims
    std::vector<double> values(e.props.size(), 0.0);
    for (uint64_t n = 0; n < e.count; ++n) {
      for (size_t k = 0; k < e.props.size(); ++k) {
        const Property& p = e.props[k];
        if (p.is_list) {
          need(TypeSize(p.count_type), "element '" + e.name + "'");
          const double count = LoadScalar(p.count_type, data.data() + pos);
          pos += TypeSize(p.count_type);
          if (count < 0) throw IoError(file, "negative list length in '" + e.name + "'");
          const size_t bytes = static_cast<size_t>(count) * TypeSize(p.type);
          need(bytes, "element '" + e.name + "'");
          pos += bytes;
          values[k] = std::nan("");
        } else {
          need(TypeSize(p.type), "element '" + e.name + "'");
          values[k] = LoadScalar(p.type, data.data() + pos);
          pos += TypeSize(p.type);
        }
      }
      if (layout) StoreVertex(values, *layout, n, file, cloud);
    }
  }
  if (!seen_vertex) throw IoError(file, "PLY file has no vertex element");
}

bool ParseAsciiNumber(const std::string& token, PlyType type, double* value) {
  const char* end = token.data() + token.size();
  const auto [ptr, ec] = std::from_chars(token.data(), end, *value);
  if (ec != std::errc() || ptr != end) return false;
  if (IsFloatType(type)) return true;
  // Integral types: a whole number that fits the type.
  if (*value != std::floor(*value)) return false;
  const double lo = (type == PlyType::kInt8)    ? -128.0
                    : (type == PlyType::kInt16) ? -32768.0
                    : (type == PlyType::kInt32) ? -2147483648.0
                                                : 0.0;
  const double hi = (type == PlyType::kInt8)     ? 127.0
                    : (type == PlyType::kUint8)  ? 255.0
                    : (type == PlyType::kInt16)  ? 32767.0
                    : (type == PlyType::kUint16) ? 65535.0
                    : (type == PlyType::kInt32)  ? 2147483647.0
                                                 : 4294967295.0;
  return *value >= lo && *value <= hi;
}

void ReadAscii(const std::string& data, const Header& h, const fs::path& file, PointCloud* cloud) {
  std::istringstream in(data.substr(h.data_offset));
  size_t line_no = h.lines;
  std::string line;
  bool seen_vertex = false;
  for (const Element& e : h.elements) {
    const bool is_vertex = e.name == "vertex" && !seen_vertex;
    std::optional<VertexLayout> layout;
    if (is_vertex) {
      seen_vertex = true;
      layout = LayoutOf(e, file);
      for (const auto& [k, name] : layout->extra) cloud->extra[name];  // present even when empty
      // Every entry needs at least two bytes ("0\n"): caps the reservation on a lying header.
      cloud->points.reserve(std::min<uint64_t>(e.count, data.size() / 2));
    }
    std::vector<double> values(e.props.size(), 0.0);
    for (uint64_t n = 0; n < e.count; ++n) {
      std::vector<std::string> t;
      while (t.empty()) {
        if (!std::getline(in, line)) {
          throw IoError(file, line_no, "file ends inside element '" + e.name + "' (entry " +
                                           std::to_string(n) + " of " +
                                           std::to_string(e.count) + ")");
        }
        ++line_no;
        t = Tokens(line);
      }
      size_t next = 0;
      auto take = [&](PlyType type) {
        if (next >= t.size()) throw IoError(file, line_no, "too few values");
        double v = 0.0;
        if (!ParseAsciiNumber(t[next], type, &v)) {
          throw IoError(file, line_no, "bad value '" + t[next] + "'");
        }
        ++next;
        return v;
      };
      for (size_t k = 0; k < e.props.size(); ++k) {
        const Property& p = e.props[k];
        if (p.is_list) {
          const double count = take(p.count_type);
          if (count < 0) throw IoError(file, line_no, "negative list length");
          if (count > static_cast<double>(t.size())) throw IoError(file, line_no, "too few values");
          for (size_t j = 0; j < static_cast<size_t>(count); ++j) take(p.type);
          values[k] = std::nan("");
        } else {
          values[k] = take(p.type);
        }
      }
      if (next != t.size()) throw IoError(file, line_no, "too many values");
      if (layout) StoreVertex(values, *layout, n, file, cloud);
    }
  }
  if (!seen_vertex) throw IoError(file, "PLY file has no vertex element");
}

bool IsReservedName(const std::string& name) {
  for (const char* r : {"x", "y", "z", "nx", "ny", "nz", "red", "green", "blue"}) {
    if (name == r) return true;
  }
  return false;
}

}  // namespace

void WritePly(const std::filesystem::path& file, const PointCloud& cloud) {
  const size_t n = cloud.points.size();
  if (!cloud.normals.empty() && cloud.normals.size() != n) {
    throw std::invalid_argument("WritePly: " + std::to_string(cloud.normals.size()) +
                                " normals for " + std::to_string(n) + " points");
  }
  if (!cloud.colors.empty() && cloud.colors.size() != n) {
    throw std::invalid_argument("WritePly: " + std::to_string(cloud.colors.size()) +
                                " colours for " + std::to_string(n) + " points");
  }
  for (const auto& [name, values] : cloud.extra) {
    const bool bad_name = name.empty() || IsReservedName(name) ||
                          std::any_of(name.begin(), name.end(), [](char c) {
                            return std::isspace(static_cast<unsigned char>(c)) != 0 ||
                                   !std::isprint(static_cast<unsigned char>(c));
                          });
    if (bad_name) throw std::invalid_argument("WritePly: bad extra field name '" + name + "'");
    if (values.size() != n) {
      throw std::invalid_argument("WritePly: extra field '" + name + "' has " +
                                  std::to_string(values.size()) + " values for " +
                                  std::to_string(n) + " points");
    }
  }

  std::string header = "ply\nformat binary_little_endian 1.0\ncomment written by hsdslam\n";
  header += "element vertex " + std::to_string(n) + "\n";
  header += "property float x\nproperty float y\nproperty float z\n";
  if (!cloud.normals.empty()) header += "property float nx\nproperty float ny\nproperty float nz\n";
  if (!cloud.colors.empty()) {
    header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  }
  for (const auto& [name, values] : cloud.extra) header += "property float " + name + "\n";
  header += "end_header\n";

  const size_t stride = 12 + (cloud.normals.empty() ? 0 : 12) + (cloud.colors.empty() ? 0 : 3) +
                        4 * cloud.extra.size();
  std::string body(n * stride, '\0');
  char* p = body.data();
  for (size_t i = 0; i < n; ++i) {
    for (int k = 0; k < 3; ++k, p += 4) StoreLittleEndian(cloud.points[i][k], p);
    if (!cloud.normals.empty()) {
      for (int k = 0; k < 3; ++k, p += 4) StoreLittleEndian(cloud.normals[i][k], p);
    }
    if (!cloud.colors.empty()) {
      for (int k = 0; k < 3; ++k) *p++ = static_cast<char>(cloud.colors[i][k]);
    }
    for (const auto& [name, values] : cloud.extra) {
      StoreLittleEndian(values[i], p);
      p += 4;
    }
  }

  if (file.has_parent_path()) fs::create_directories(file.parent_path());
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  if (!out) throw IoError(file, "cannot open for writing");
  out.write(header.data(), static_cast<std::streamsize>(header.size()));
  out.write(body.data(), static_cast<std::streamsize>(body.size()));
  out.close();
  if (!out) throw IoError(file, "write failed");
}

PointCloud ReadPly(const std::filesystem::path& file) {
  if (!fs::exists(file)) throw IoError(file, "file does not exist");
  if (fs::is_directory(file)) throw IoError(file, "is a folder, not a file");
  std::ifstream in(file, std::ios::binary);
  if (!in) throw IoError(file, "cannot open for reading");
  const std::string data((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const Header h = ParseHeader(data, file);
  PointCloud cloud;
  if (h.ascii) {
    ReadAscii(data, h, file, &cloud);
  } else {
    ReadBinary(data, h, file, &cloud);
  }
  return cloud;
}

}  // namespace hsdslam::io
