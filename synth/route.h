// The drive: a lane-following path through the town's road grid (straights joined by circular
// fillets at the intersections), a speed profile with bounded lateral and longitudinal
// acceleration, and the camera pose at any time.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "geometry/se3.h"

namespace hsdslam::synth {

// kPan: the car stands still mid-block while the camera turns (yaw sweeps of +-70 deg with
// some pitch and roll), so every view overlaps every other: the shape that makes a sparse map's
// covisibility graph dense (a car waiting at a junction, a handheld camera panning).
enum class Preset { kLoop, kFigure8, kStreet, kShort, kPan };
Preset ParsePreset(const std::string& name);  // throws std::invalid_argument
std::string PresetName(Preset p);

struct RouteOptions {
  Preset preset = Preset::kLoop;
  double block_period_m = 60.0;  // road centreline spacing of the grid
  double lane_offset_m = 1.75;   // drive on the right lane
  double camera_height_m = 1.65;
  double rate_hz = 10.0;
  double min_speed_mps = 5.0;
  double max_speed_mps = 15.0;
  double lateral_accel_mps2 = 3.0;  // bounds the speed in turns
  double longitudinal_accel_mps2 = 1.2;
  double right_turn_radius_m = 8.0;
  double left_turn_radius_m = 11.0;
  bool sway = true;  // small smooth pitch/roll/heave of the car body
  // 0: the preset's default length (loop: two laps, figure8: one lap, street: 600, short: 100,
  // pan: 2000).
  size_t frames = 0;
  uint64_t seed = 1;
  void Check() const;
};

// The map frame: x east, y north, z up, road surface at z = 0, grid nodes at (i, j) * period.
class Route {
 public:
  explicit Route(const RouteOptions& options);

  size_t NumFrames() const { return num_frames_; }
  double FrameTime(size_t i) const { return static_cast<double>(i) / options_.rate_hz; }
  // Camera (x right, y down, z forward) to map, at time t in seconds from the first frame.
  geometry::SE3 T_map_cam(double t) const;
  double ArcLengthAt(double t) const;
  double SpeedAt(double t) const;
  // Grid nodes visited (i, j), and their bounding box, so the town can cover the drive.
  const std::vector<Eigen::Vector2i>& Nodes() const { return nodes_; }
  Eigen::Vector2i MinNode() const;
  Eigen::Vector2i MaxNode() const;
  double Length() const { return length_; }
  const RouteOptions& options() const { return options_; }

 private:
  struct Piece {  // a straight (radius 0) or a circular arc
    double s0 = 0, length = 0;
    Eigen::Vector2d start = Eigen::Vector2d::Zero(), dir = Eigen::Vector2d::UnitX();  // start + dir * s
    Eigen::Vector2d center = Eigen::Vector2d::Zero();  // arc
    double radius = 0, angle0 = 0, sign = 1;  // sign +1: counter-clockwise (left turn)
  };
  void Build(const std::vector<Eigen::Vector2i>& nodes, bool closed);
  void BuildSpeedProfile();
  void Integrate(double duration);
  geometry::SE3 PanPose(double t) const;
  void PointAt(double s, Eigen::Vector2d* p, double* heading, double* curvature) const;

  RouteOptions options_;
  std::vector<Eigen::Vector2i> nodes_;
  std::vector<Piece> pieces_;
  std::vector<double> piece_vmax_;
  double length_ = 0, s_start_ = 0;
  double ds_ = 0.25;
  std::vector<double> speed_;     // on the s grid
  std::vector<double> s_of_t_;    // on a fine time grid
  double dt_fine_ = 0.005;
  size_t num_frames_ = 0;
  std::array<double, 6> sway_phase_{};
};

}  // namespace hsdslam::synth
