#include "io/trajectory.h"

#include <cmath>
#include <fstream>
#include <iomanip>
#include <sstream>
#include <string>

#include "io/error.h"

namespace hsdslam::io {

namespace {

using geometry::Mat3;
using geometry::Mat34;
using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

// Rotations in files written by other tools are orthonormal to ~1e-6 (float printing);
// anything far from a rotation is an error, not something to project silently.
constexpr double kRotationTolerance = 1e-2;

std::vector<double> ParseNumbers(const std::string& line, const std::filesystem::path& file,
                                 size_t line_no) {
  std::vector<double> values;
  std::string token;
  std::istringstream ss(line);
  while (ss >> token) {
    size_t used = 0;
    double v = 0.0;
    try {
      v = std::stod(token, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used != token.size()) {
      throw IoError(file, line_no, "not a number: '" + token + "'");
    }
    if (!std::isfinite(v)) throw IoError(file, line_no, "non-finite value '" + token + "'");
    values.push_back(v);
  }
  return values;
}

bool IsBlankOrComment(const std::string& line) {
  for (char c : line) {
    if (c == '#') return true;
    if (!std::isspace(static_cast<unsigned char>(c))) return false;
  }
  return true;
}

std::ifstream OpenForReading(const std::filesystem::path& file) {
  if (!std::filesystem::exists(file)) throw IoError(file, "file does not exist");
  if (std::filesystem::is_directory(file)) throw IoError(file, "is a folder, not a file");
  std::ifstream in(file);
  if (!in) throw IoError(file, "cannot open for reading");
  return in;
}

SE3 PoseFrom12(const double* v, const std::filesystem::path& file, size_t line_no) {
  Mat34 T;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) T(r, c) = v[4 * r + c];
  }
  const Mat3 R = T.leftCols<3>();
  if (!geometry::IsRotation(R, kRotationTolerance)) {
    throw IoError(file, line_no, "rotation part is not a rotation matrix");
  }
  return SE3::FromMatrix34(T);
}

}  // namespace

Trajectory ReadKittiTrajectory(const std::filesystem::path& file, double rate_hz) {
  if (!(rate_hz > 0)) throw IoError(file, "rate must be positive");
  std::ifstream in = OpenForReading(file);
  Trajectory traj;
  std::string line;
  size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (IsBlankOrComment(line)) continue;
    const std::vector<double> v = ParseNumbers(line, file, line_no);
    if (v.size() == 12) {
      traj.stamps.push_back(static_cast<double>(traj.poses.size()) / rate_hz);
      traj.poses.push_back(PoseFrom12(v.data(), file, line_no));
    } else if (v.size() == 13) {
      traj.stamps.push_back(v[0]);
      traj.poses.push_back(PoseFrom12(v.data() + 1, file, line_no));
    } else {
      throw IoError(
          file, line_no,
          "expected 12 numbers (or 13 with a timestamp), found " + std::to_string(v.size()));
    }
  }
  if (traj.empty()) throw IoError(file, "no poses in file");
  return traj;
}

Trajectory ReadTumTrajectory(const std::filesystem::path& file) {
  std::ifstream in = OpenForReading(file);
  Trajectory traj;
  std::string line;
  size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (IsBlankOrComment(line)) continue;
    const std::vector<double> v = ParseNumbers(line, file, line_no);
    if (v.size() != 8) {
      throw IoError(
          file, line_no,
          "expected 8 numbers (t tx ty tz qx qy qz qw), found " + std::to_string(v.size()));
    }
    const Eigen::Quaterniond q(v[7], v[4], v[5], v[6]);
    const double norm = q.norm();
    if (std::abs(norm - 1.0) > kRotationTolerance) {
      throw IoError(file, line_no, "quaternion is not of unit length");
    }
    if (!traj.stamps.empty() && v[0] < traj.stamps.back()) {
      throw IoError(file, line_no, "timestamps go backwards");
    }
    traj.stamps.push_back(v[0]);
    traj.poses.emplace_back(SO3(q), Vec3(v[1], v[2], v[3]));
  }
  if (traj.empty()) throw IoError(file, "no poses in file");
  return traj;
}

Trajectory ReadTrajectory(const std::filesystem::path& file, TrajectoryFormat* detected) {
  std::ifstream in = OpenForReading(file);
  std::string line;
  size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (IsBlankOrComment(line)) continue;
    const size_t n = ParseNumbers(line, file, line_no).size();
    if (n == 8) {
      if (detected) *detected = TrajectoryFormat::kTum;
      return ReadTumTrajectory(file);
    }
    if (n == 12 || n == 13) {
      if (detected) *detected = TrajectoryFormat::kKitti;
      return ReadKittiTrajectory(file);
    }
    throw IoError(
        file, line_no,
        "cannot tell the format: " + std::to_string(n) + " numbers (TUM has 8, KITTI 12 or 13)");
  }
  throw IoError(file, "no poses in file");
}

namespace {
std::ofstream OpenForWriting(const std::filesystem::path& file) {
  if (file.has_parent_path()) std::filesystem::create_directories(file.parent_path());
  std::ofstream out(file);
  if (!out) throw IoError(file, "cannot open for writing");
  out << std::setprecision(9);
  return out;
}
}  // namespace

void WriteKittiTrajectory(const std::filesystem::path& file, const Trajectory& traj) {
  std::ofstream out = OpenForWriting(file);
  for (const SE3& T : traj.poses) {
    const Mat34 M = T.Matrix34();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 4; ++c) {
        out << M(r, c) << ((r == 2 && c == 3) ? '\n' : ' ');
      }
    }
  }
  if (!out) throw IoError(file, "write failed");
}

void WriteTumTrajectory(const std::filesystem::path& file, const Trajectory& traj) {
  if (traj.stamps.size() != traj.poses.size()) {
    throw IoError(file, "trajectory has " + std::to_string(traj.stamps.size()) + " stamps for " +
                            std::to_string(traj.poses.size()) + " poses");
  }
  std::ofstream out = OpenForWriting(file);
  for (size_t i = 0; i < traj.size(); ++i) out << TumLine(traj.stamps[i], traj.poses[i]);
  if (!out) throw IoError(file, "write failed");
}

std::string TumLine(double stamp, const SE3& T_world_cam) {
  std::ostringstream out;
  const Vec3& t = T_world_cam.Translation();
  const Eigen::Quaterniond& q = T_world_cam.Rotation().Quaternion();
  out << std::fixed << std::setprecision(6) << stamp << std::defaultfloat << std::setprecision(9)
      << ' ' << t.x() << ' ' << t.y() << ' ' << t.z() << ' ' << q.x() << ' ' << q.y() << ' '
      << q.z() << ' ' << q.w() << '\n';
  return out.str();
}

}  // namespace hsdslam::io
