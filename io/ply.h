// Binary little-endian PLY point clouds with optional colour, normal and extra float fields.
#pragma once

#include <array>
#include <cstdint>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <Eigen/Core>

namespace hsdslam::io {

struct PointCloud {
  std::vector<Eigen::Vector3f> points;
  std::vector<Eigen::Vector3f> normals;                    // empty or one per point
  std::vector<std::array<uint8_t, 3>> colors;              // RGB; empty or one per point
  std::map<std::string, std::vector<float>> extra;         // name -> one value per point
  size_t size() const { return points.size(); }
};

void WritePly(const std::filesystem::path& file, const PointCloud& cloud);
// Reads binary little-endian or ASCII PLY vertices (x,y,z and the fields above; float or double,
// uchar colours). Other elements (faces) are skipped. Throws IoError on malformed files.
PointCloud ReadPly(const std::filesystem::path& file);

}  // namespace hsdslam::io
