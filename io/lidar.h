// LiDAR scans on disk (KITTI Velodyne .bin: float32 x, y, z, reflectance per point, little-endian)
// and their projection into a camera as a sparse depth map.
#pragma once

#include <filesystem>

#include <opencv2/core.hpp>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "io/sequence.h"

namespace hsdslam::io {

// Throws IoError naming the file when it is missing or its size is not a multiple of 16 bytes.
LidarScan ReadKittiVelodyneBin(const std::filesystem::path& file);
void WriteKittiVelodyneBin(const std::filesystem::path& file, const LidarScan& scan);

// CV_32FC1 sparse depth of camera().width() x height(): z of each point in the camera (pixel =
// the projection rounded to the nearest integer), the nearest point winning where several land on
// one pixel, 0 elsewhere. Points closer than min_depth or non-finite are dropped.
cv::Mat ProjectLidarToDepth(const LidarScan& scan, const geometry::SE3& T_cam_lidar,
                            const geometry::PinholeCamera& camera, double min_depth = 0.1);

}  // namespace hsdslam::io
