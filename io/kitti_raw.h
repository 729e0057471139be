// Reader for one KITTI raw drive, <date>/<date>_drive_XXXX_sync, with the calibration files in the
// date folder, ground truth from the OXTS GPS/IMU, and the KITTI depth benchmark's ground truth.
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "geometry/se3.h"
#include "io/sequence.h"

namespace hsdslam::io {

// True when `dir` holds image_02/data or image_00/data.
bool LooksLikeKittiRawDrive(const std::filesystem::path& dir);

// Frames are the images of image_02/data (else image_00/data), which need not be consecutive.
// Camera() is the rectified image_02 (P_rect_02). Throws IoError naming the file on bad input.
std::unique_ptr<Sequence> OpenKittiRaw(const std::filesystem::path& drive_dir);

// One line of an oxts/data/*.txt file: the first six fields are what the pose needs.
struct OxtsPacket {
  double lat_deg = 0, lon_deg = 0, alt_m = 0;  // WGS84
  double roll = 0, pitch = 0, yaw = 0;         // radians
};
OxtsPacket ReadOxtsPacket(const std::filesystem::path& file);

// KITTI devkit conversion: Mercator projection with the scale of the first packet's latitude,
// orientation Rz(yaw) Ry(pitch) Rx(roll); returns T_imu0_imu for every packet (first = identity).
std::vector<geometry::SE3> OxtsToPoses(const std::vector<OxtsPacket>& packets);

// "2011-09-26 13:02:25.964389445" -> nanoseconds since 1970-01-01 (UTC is assumed); nullopt when
// the text is not of that form or the year is outside 1900-2200.
std::optional<int64_t> ParseKittiTimestampNs(const std::string& text);

}  // namespace hsdslam::io
