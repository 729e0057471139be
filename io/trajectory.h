// Trajectories (timestamped T_world_cam poses) and their KITTI / TUM text formats.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "geometry/se3.h"

namespace hsdslam::io {

struct Trajectory {
  std::vector<double> stamps;        // seconds; for KITTI files the frame index / rate
  std::vector<geometry::SE3> poses;  // T_world_cam
  size_t size() const { return poses.size(); }
  bool empty() const { return poses.empty(); }
};

enum class TrajectoryFormat { kKitti, kTum };

// KITTI: 12 numbers per line (row-major 3x4 [R|t]); 13 numbers = a leading timestamp.
// Stamps are the index / rate_hz when the file carries none.
Trajectory ReadKittiTrajectory(const std::filesystem::path& file, double rate_hz = 10.0);
// TUM: "timestamp tx ty tz qx qy qz qw"; '#' comments allowed.
Trajectory ReadTumTrajectory(const std::filesystem::path& file);
// Chooses by content: 8 numbers a line -> TUM, 12 or 13 -> KITTI.
Trajectory ReadTrajectory(const std::filesystem::path& file, TrajectoryFormat* detected = nullptr);

void WriteKittiTrajectory(const std::filesystem::path& file, const Trajectory& traj);
void WriteTumTrajectory(const std::filesystem::path& file, const Trajectory& traj);
// One line of a TUM file (with its newline), as WriteTumTrajectory writes it.
std::string TumLine(double stamp, const geometry::SE3& T_world_cam);

}  // namespace hsdslam::io
