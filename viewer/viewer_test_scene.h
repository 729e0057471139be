// A small known run output for the viewer tests: a flat red-to-yellow plane (the ground, 1.5 m
// below the camera) seen by a camera driving forward along +z.
#pragma once

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>

#include "io/ply.h"
#include "io/trajectory.h"

namespace hsdslam::viewer {

// `points` on a regular grid over x in [-5, 5], z in [0, 20] at y = 1.5; `poses` poses along z,
// every 5th a keyframe, and one loop from the last pose to pose 2.
inline void WriteTestRun(const std::filesystem::path& dir, int points, int poses) {
  io::PointCloud map;
  // Twice as many rows (along z, 20 m) as columns (along x, 10 m): an even spacing.
  const int cols = std::max(2, static_cast<int>(std::lround(std::sqrt(points / 2.0))));
  const int rows = (points + cols - 1) / cols;
  for (int i = 0; i < points; ++i) {
    const float u = float(i % cols) / (cols - 1), v = float(i / cols) / std::max(1, rows - 1);
    map.points.emplace_back(-5.f + 10.f * u, 1.5f, 20.f * v);
    map.colors.push_back({230, uint8_t(40 + 60 * v), 30});
    map.extra["confidence"].push_back(3.f + i % 7);
  }
  io::WritePly(dir / "map.ply", map);
  io::Trajectory traj;
  std::ofstream frames(dir / "frames.csv");
  frames << "frame,timestamp,status,keyframe\n";
  for (int k = 0; k < poses; ++k) {
    traj.stamps.push_back(0.1 * k);
    traj.poses.emplace_back(geometry::SO3(), geometry::Vec3(0, 0, 20.0 * k / poses));
    frames << k << ',' << 0.1 * k << ",tracked," << (k % 5 == 0 ? 1 : 0) << '\n';
  }
  io::WriteTumTrajectory(dir / "trajectory.tum", traj);
  std::ofstream(dir / "loops.csv") << "frame,matched_frame\n" << poses - 1 << ",2\n";
}

}  // namespace hsdslam::viewer
