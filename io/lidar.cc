#include "io/lidar.h"

#include <bit>
#include <cmath>
#include <cstring>
#include <fstream>
#include <stdexcept>

#include "io/error.h"

namespace hsdslam::io {

// The format is little-endian float32; reading by memcpy is only right on such hosts.
static_assert(std::endian::native == std::endian::little,
              "Velodyne .bin I/O assumes little-endian");

LidarScan ReadKittiVelodyneBin(const std::filesystem::path& file) {
  std::error_code ec;
  if (!std::filesystem::exists(file, ec)) throw IoError(file, "LiDAR scan does not exist");
  if (!std::filesystem::is_regular_file(file, ec)) throw IoError(file, "LiDAR scan is not a file");
  const auto bytes = std::filesystem::file_size(file, ec);
  if (ec) throw IoError(file, "cannot read the size of the LiDAR scan: " + ec.message());
  constexpr size_t kPointBytes = 4 * sizeof(float);
  if (bytes % kPointBytes != 0) {
    throw IoError(file, "size " + std::to_string(bytes) +
                            " bytes is not a multiple of 16 (4 float32 per point): truncated?");
  }
  std::ifstream in(file, std::ios::binary);
  if (!in) throw IoError(file, "cannot open LiDAR scan for reading");
  LidarScan scan;
  scan.points.resize(bytes / kPointBytes);
  if (bytes > 0) {
    in.read(reinterpret_cast<char*>(scan.points.data()), static_cast<std::streamsize>(bytes));
    if (static_cast<uintmax_t>(in.gcount()) != bytes) {
      throw IoError(file, "short read of LiDAR scan");
    }
  }
  return scan;
}

void WriteKittiVelodyneBin(const std::filesystem::path& file, const LidarScan& scan) {
  if (file.has_parent_path()) std::filesystem::create_directories(file.parent_path());
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  if (!out) throw IoError(file, "cannot open for writing");
  for (const Eigen::Vector4f& p : scan.points) {
    float v[4] = {p[0], p[1], p[2], p[3]};
    out.write(reinterpret_cast<const char*>(v), sizeof(v));
  }
  if (!out) throw IoError(file, "write failed");
}

cv::Mat ProjectLidarToDepth(const LidarScan& scan, const geometry::SE3& T_cam_lidar,
                            const geometry::PinholeCamera& camera, double min_depth) {
  if (const auto why = camera.Validate()) {
    throw std::invalid_argument("ProjectLidarToDepth: bad camera: " + *why);
  }
  if (!(min_depth > 0) || !std::isfinite(min_depth)) {
    throw std::invalid_argument("ProjectLidarToDepth: min_depth must be positive and finite");
  }
  cv::Mat depth(camera.height(), camera.width(), CV_32FC1, cv::Scalar(0.0f));
  const geometry::Mat3 R = T_cam_lidar.RotationMatrix();
  const geometry::Vec3& t = T_cam_lidar.Translation();
  for (const Eigen::Vector4f& p : scan.points) {
    const Eigen::Vector3d p_lidar = p.head<3>().cast<double>();
    if (!p_lidar.allFinite()) continue;
    const Eigen::Vector3d p_cam = R * p_lidar + t;
    if (!(p_cam.z() >= min_depth)) continue;
    const auto uv = camera.Project(p_cam);
    if (!uv || !uv->allFinite()) continue;
    const double u = std::round(uv->x());
    const double v = std::round(uv->y());
    if (u < 0 || v < 0 || u >= camera.width() || v >= camera.height()) continue;
    float& d = depth.at<float>(static_cast<int>(v), static_cast<int>(u));
    const float z = static_cast<float>(p_cam.z());
    if (d == 0.0f || z < d) d = z;
  }
  return depth;
}

}  // namespace hsdslam::io
