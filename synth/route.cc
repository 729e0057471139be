#include "synth/route.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <random>
#include <stdexcept>

#include "synth/random.h"

namespace hsdslam::synth {

namespace {

constexpr double kStartOffsetM = 30.0;  // start mid-block, away from a corner

double Deg(double d) { return d * std::numbers::pi / 180.0; }

Eigen::Vector2d RightNormal(const Eigen::Vector2d& d) { return {d.y(), -d.x()}; }
Eigen::Vector2d LeftNormal(const Eigen::Vector2d& d) { return {-d.y(), d.x()}; }

double Cross(const Eigen::Vector2d& a, const Eigen::Vector2d& b) {
  return a.x() * b.y() - a.y() * b.x();
}

// One lap (closed) or one repeating step (open) of each preset, in grid nodes.
std::vector<Eigen::Vector2i> Pattern(Preset p) {
  switch (p) {
    case Preset::kLoop:  // a 2x1-block circuit, counter-clockwise
      return {{0, 0}, {2, 0}, {2, 1}, {0, 1}};
    case Preset::kFigure8:  // crosses itself at node (1, 0), going straight both times
      return {{0, 0}, {2, 0}, {2, 1}, {1, 1}, {1, -1}, {0, -1}};
    case Preset::kStreet:
    case Preset::kShort:  // a staircase: never revisits a street
    case Preset::kPan:    // only its first street is used, standing still
      return {{0, 0}, {4, 0}, {4, 1}};
  }
  return {};
}

bool IsClosed(Preset p) { return p == Preset::kLoop || p == Preset::kFigure8; }

}  // namespace

Preset ParsePreset(const std::string& name) {
  if (name == "loop") return Preset::kLoop;
  if (name == "figure8") return Preset::kFigure8;
  if (name == "street") return Preset::kStreet;
  if (name == "short") return Preset::kShort;
  if (name == "pan") return Preset::kPan;
  throw std::invalid_argument("unknown preset '" + name +
                              "' (expected loop, figure8, street, short, pan)");
}

std::string PresetName(Preset p) {
  switch (p) {
    case Preset::kLoop: return "loop";
    case Preset::kFigure8: return "figure8";
    case Preset::kStreet: return "street";
    case Preset::kShort: return "short";
    case Preset::kPan: return "pan";
  }
  return "?";
}

void RouteOptions::Check() const {
  auto fail = [](const std::string& m) { throw std::invalid_argument("RouteOptions: " + m); };
  if (!(block_period_m >= 30.0 && block_period_m <= 500.0)) fail("block_period_m must be in [30, 500]");
  if (!(lane_offset_m > 0.0 && lane_offset_m < 4.0)) fail("lane_offset_m must be in (0, 4)");
  if (!(camera_height_m > 0.2 && camera_height_m < 10.0)) fail("camera_height_m must be in (0.2, 10)");
  if (!(rate_hz > 0.0 && rate_hz <= 1000.0)) fail("rate_hz must be in (0, 1000]");
  if (!(min_speed_mps > 0.0 && max_speed_mps >= min_speed_mps && max_speed_mps <= 60.0)) {
    fail("speeds must satisfy 0 < min_speed_mps <= max_speed_mps <= 60");
  }
  if (!(lateral_accel_mps2 > 0.0) || !(longitudinal_accel_mps2 > 0.0)) fail("accelerations must be > 0");
  if (!(right_turn_radius_m >= 2.0 && left_turn_radius_m >= 2.0 &&
        right_turn_radius_m < block_period_m / 3 && left_turn_radius_m < block_period_m / 3)) {
    fail("turn radii must be in [2, block_period_m / 3)");
  }
  if (frames > 1000000) fail("frames must be at most 1000000");
}

Route::Route(const RouteOptions& options) : options_(options) {
  options_.Check();
  std::mt19937_64 rng(HashCombine(options_.seed, 0x726f757465ULL));  // "route"
  for (double& ph : sway_phase_) ph = Uniform(rng, 0.0, 2.0 * std::numbers::pi);
  const uint64_t speed_seed = rng();

  const std::vector<Eigen::Vector2i> pattern = Pattern(options_.preset);
  const bool closed = IsClosed(options_.preset);
  const size_t default_frames = options_.preset == Preset::kStreet  ? 600
                                : options_.preset == Preset::kShort ? 100
                                : options_.preset == Preset::kPan   ? 2000
                                                                    : 0;
  if (options_.preset == Preset::kPan) {  // no driving: the length is the frame count
    Build(pattern, false);
    piece_vmax_.assign(pieces_.size(), options_.min_speed_mps);
    BuildSpeedProfile();
    s_of_t_.assign(1, s_start_);
    num_frames_ = options_.frames > 0 ? options_.frames : default_frames;
  }
  const int default_laps = options_.preset == Preset::kLoop ? 2 : 1;
  for (int reps = closed ? default_laps : 2; options_.preset != Preset::kPan; ++reps) {
    std::vector<Eigen::Vector2i> nodes;
    if (closed) {
      for (int r = 0; r < reps; ++r) nodes.insert(nodes.end(), pattern.begin(), pattern.end());
      nodes.push_back(pattern[0]);
      nodes.push_back(pattern[1]);
    } else {
      const Eigen::Vector2i step = pattern.back() - pattern.front();
      for (int r = 0; r < reps; ++r) {
        for (size_t k = (r == 0 ? 0 : 1); k < pattern.size(); ++k) nodes.push_back(pattern[k] + r * step);
      }
      nodes.push_back(pattern.back() + (reps - 1) * step + Eigen::Vector2i(4, 0));
    }
    Build(nodes, closed);
    std::mt19937_64 speed_rng(speed_seed);
    piece_vmax_.clear();
    for (const Piece& p : pieces_) {
      double v = Uniform(speed_rng, 0.7, 0.95) * options_.max_speed_mps;
      if (p.radius > 0) v = std::sqrt(options_.lateral_accel_mps2 * p.radius);
      piece_vmax_.push_back(std::clamp(v, options_.min_speed_mps, options_.max_speed_mps));
    }
    BuildSpeedProfile();
    // The lap length is the same each lap; the end of the wanted drive in arc length.
    double end_s = length_ - options_.block_period_m;  // keep the last segment as a run-out
    if (closed && options_.frames == 0) {
      // Each corner adds a line and an arc, so piece 2m lies on the line of piece 0 one lap on.
      const Piece& again = pieces_[2 * pattern.size()];
      const Eigen::Vector2d x0 = pieces_[0].start + pieces_[0].dir * s_start_;
      const double lap = again.s0 + (x0 - again.start).dot(again.dir) - s_start_;
      end_s = std::min(end_s, s_start_ + default_laps * lap);
    }
    Integrate(1e9);
    const double t_end_available = [&] {
      const auto it = std::lower_bound(s_of_t_.begin(), s_of_t_.end(), end_s);
      return static_cast<double>(it - s_of_t_.begin()) * dt_fine_;
    }();
    const size_t available = static_cast<size_t>(std::floor(t_end_available * options_.rate_hz));
    const size_t wanted = options_.frames > 0      ? options_.frames
                          : default_frames > 0 ? default_frames
                                               : available;
    if (available >= wanted || reps > 100000) {
      if (available < wanted) throw std::invalid_argument("RouteOptions: too many frames");
      num_frames_ = wanted;
      break;
    }
  }
  // Node list for the town's extent.
  nodes_.clear();
  for (const Piece& p : pieces_) {
    const Eigen::Vector2d q = (p.radius > 0 ? p.center : p.start) / options_.block_period_m;
    nodes_.emplace_back(static_cast<int>(std::lround(q.x())), static_cast<int>(std::lround(q.y())));
  }
}

void Route::Build(const std::vector<Eigen::Vector2i>& nodes, bool /*closed*/) {
  pieces_.clear();
  const double P = options_.block_period_m, off = options_.lane_offset_m;
  auto node = [&](size_t k) { return Eigen::Vector2d(nodes[k].x() * P, nodes[k].y() * P); };
  Eigen::Vector2d cursor;
  {
    const Eigen::Vector2d d = (node(1) - node(0)).normalized();
    cursor = node(0) + RightNormal(d) * off;
  }
  double s = 0;
  for (size_t k = 0; k + 1 < nodes.size(); ++k) {
    const Eigen::Vector2d d1 = (node(k + 1) - node(k)).normalized();
    Eigen::Vector2d seg_end = node(k + 1) + RightNormal(d1) * off;
    const bool has_next = k + 2 < nodes.size();
    Eigen::Vector2d d2 = d1;
    if (has_next) d2 = (node(k + 2) - node(k + 1)).normalized();
    const double turn = Cross(d1, d2);
    if (!has_next || std::abs(turn) < 0.5) {
      Piece p;
      p.s0 = s;
      p.start = cursor;
      p.dir = d1;
      p.length = (seg_end - cursor).dot(d1);
      pieces_.push_back(p);
      s += p.length;
      cursor = seg_end;
      if (has_next && d2.dot(d1) < 0) throw std::logic_error("route has a U-turn");
      continue;
    }
    const bool left = turn > 0;
    const double r = left ? options_.left_turn_radius_m : options_.right_turn_radius_m;
    const Eigen::Vector2d corner = node(k + 1) + off * (RightNormal(d1) + RightNormal(d2));
    const Eigen::Vector2d t1 = corner - d1 * r, t2 = corner + d2 * r;
    Piece line;
    line.s0 = s;
    line.start = cursor;
    line.dir = d1;
    line.length = (t1 - cursor).dot(d1);
    pieces_.push_back(line);
    s += line.length;
    Piece arc;
    arc.s0 = s;
    arc.radius = r;
    arc.sign = left ? 1.0 : -1.0;
    arc.center = t1 + (left ? LeftNormal(d1) : RightNormal(d1)) * r;
    arc.angle0 = std::atan2(t1.y() - arc.center.y(), t1.x() - arc.center.x());
    arc.length = r * std::numbers::pi / 2;
    pieces_.push_back(arc);
    s += arc.length;
    cursor = t2;
  }
  length_ = s;
  s_start_ = kStartOffsetM;
}

void Route::PointAt(double s, Eigen::Vector2d* p, double* heading, double* curvature) const {
  s = std::clamp(s, 0.0, length_);
  auto it = std::upper_bound(pieces_.begin(), pieces_.end(), s,
                             [](double v, const Piece& q) { return v < q.s0; });
  const Piece& q = *std::prev(it == pieces_.begin() ? std::next(it) : it);
  const double u = s - q.s0;
  if (q.radius <= 0) {
    *p = q.start + q.dir * u;
    *heading = std::atan2(q.dir.y(), q.dir.x());
    *curvature = 0;
  } else {
    const double a = q.angle0 + q.sign * u / q.radius;
    *p = q.center + q.radius * Eigen::Vector2d(std::cos(a), std::sin(a));
    *heading = a + q.sign * std::numbers::pi / 2;
    *curvature = q.sign / q.radius;
  }
}

void Route::BuildSpeedProfile() {
  const size_t n = static_cast<size_t>(std::ceil(length_ / ds_)) + 1;
  speed_.assign(n, options_.max_speed_mps);
  size_t piece = 0;
  for (size_t i = 0; i < n; ++i) {
    const double s = static_cast<double>(i) * ds_;
    while (piece + 1 < pieces_.size() && pieces_[piece + 1].s0 <= s) ++piece;
    speed_[i] = piece_vmax_[piece];
    // Arcs bound the speed slightly before and after them too, so the car is slow on entry.
    for (size_t k = (piece > 0 ? piece - 1 : 0); k < std::min(pieces_.size(), piece + 2); ++k) {
      const Piece& q = pieces_[k];
      if (q.radius > 0 && s >= q.s0 - 2.0 && s <= q.s0 + q.length + 2.0) {
        speed_[i] = std::min(speed_[i], piece_vmax_[k]);
      }
    }
  }
  const double a2 = 2.0 * options_.longitudinal_accel_mps2 * ds_;
  for (size_t i = 1; i < n; ++i) speed_[i] = std::min(speed_[i], std::sqrt(speed_[i - 1] * speed_[i - 1] + a2));
  for (size_t i = n - 1; i-- > 0;) speed_[i] = std::min(speed_[i], std::sqrt(speed_[i + 1] * speed_[i + 1] + a2));
  // Two box filters over +-3 m round the corners of the profile: continuous acceleration.
  const int half = static_cast<int>(3.0 / ds_);
  for (int pass = 0; pass < 2; ++pass) {
    std::vector<double> prefix(n + 1, 0.0);
    for (size_t i = 0; i < n; ++i) prefix[i + 1] = prefix[i] + speed_[i];
    std::vector<double> out(n);
    for (size_t i = 0; i < n; ++i) {
      const size_t lo = i >= static_cast<size_t>(half) ? i - half : 0;
      const size_t hi = std::min(n, i + half + 1);
      out[i] = (prefix[hi] - prefix[lo]) / static_cast<double>(hi - lo);
    }
    speed_ = std::move(out);
  }
}

double Route::SpeedAt(double t) const {
  const double s = ArcLengthAt(t);
  const double x = s / ds_;
  const size_t i = std::min(speed_.size() - 2, static_cast<size_t>(std::max(0.0, std::floor(x))));
  const double f = std::clamp(x - static_cast<double>(i), 0.0, 1.0);
  return speed_[i] * (1 - f) + speed_[i + 1] * f;
}

void Route::Integrate(double duration) {
  s_of_t_.clear();
  auto v_at = [&](double s) {
    const double x = std::clamp(s / ds_, 0.0, static_cast<double>(speed_.size() - 1));
    const size_t i = std::min(speed_.size() - 2, static_cast<size_t>(x));
    const double f = x - static_cast<double>(i);
    return speed_[i] * (1 - f) + speed_[i + 1] * f;
  };
  double s = s_start_;
  for (double t = 0; t <= duration && s < length_; t += dt_fine_) {
    s_of_t_.push_back(s);
    const double mid = s + 0.5 * dt_fine_ * v_at(s);
    s += dt_fine_ * v_at(mid);
  }
}

double Route::ArcLengthAt(double t) const {
  const double x = std::max(0.0, t / dt_fine_);
  const size_t i = static_cast<size_t>(x);
  if (i + 1 >= s_of_t_.size()) return s_of_t_.back();
  const double f = x - static_cast<double>(i);
  return s_of_t_[i] * (1 - f) + s_of_t_[i + 1] * f;
}

Eigen::Vector2i Route::MinNode() const {
  Eigen::Vector2i m = nodes_.front();
  for (const auto& n : nodes_) m = m.cwiseMin(n);
  return m;
}

Eigen::Vector2i Route::MaxNode() const {
  Eigen::Vector2i m = nodes_.front();
  for (const auto& n : nodes_) m = m.cwiseMax(n);
  return m;
}

// Standing at the start, facing along the street: yaw sweeps of +-70 deg every 24 s, with slower
// pitch (+-6 deg) and roll (+-4 deg) waves, so the views keep overlapping in changing ways.
geometry::SE3 Route::PanPose(double t) const {
  Eigen::Vector2d p;
  double heading = 0, curvature = 0;
  PointAt(s_start_, &p, &heading, &curvature);
  const double w = 2 * std::numbers::pi;
  const double yaw = heading + Deg(70) * std::sin(w * t / 24.0 + sway_phase_[4]);
  const double pitch = Deg(6) * std::sin(w * t / 17.0 + sway_phase_[0]);
  const double roll = Deg(4) * std::sin(w * t / 29.0 + sway_phase_[2]);
  Eigen::Matrix3d R;
  R.col(0) = Eigen::Vector3d(std::sin(yaw), -std::cos(yaw), 0.0);
  R.col(1) = Eigen::Vector3d(0, 0, -1);
  R.col(2) = Eigen::Vector3d(std::cos(yaw), std::sin(yaw), 0.0);
  const geometry::SO3 body = geometry::SO3::Exp(Eigen::Vector3d(pitch, 0.0, roll));
  return geometry::SE3(geometry::SO3(R) * body, Eigen::Vector3d(p.x(), p.y(), options_.camera_height_m));
}

geometry::SE3 Route::T_map_cam(double t) const {
  if (options_.preset == Preset::kPan) return PanPose(t);
  const double s = ArcLengthAt(t);
  Eigen::Vector2d p;
  double heading = 0, curvature = 0;
  PointAt(s, &p, &heading, &curvature);
  const Eigen::Vector3d forward(std::cos(heading), std::sin(heading), 0.0);
  const Eigen::Vector3d right(std::sin(heading), -std::cos(heading), 0.0);
  const Eigen::Vector3d down(0, 0, -1);
  Eigen::Matrix3d R;
  R.col(0) = right;
  R.col(1) = down;
  R.col(2) = forward;
  double pitch = 0, roll = 0, heave = 0;
  if (options_.sway) {
    const double w = 2 * std::numbers::pi;
    const double v = SpeedAt(t);
    pitch = Deg(0.3) * std::sin(w * t / 2.7 + sway_phase_[0]) +
            Deg(0.15) * std::sin(w * t / 1.1 + sway_phase_[1]);
    // Body roll leans out of the turn, about 0.4 deg per m/s^2 of lateral acceleration.
    roll = Deg(0.25) * std::sin(w * t / 3.3 + sway_phase_[2]) - Deg(0.4) * v * v * curvature;
    heave = 0.01 * std::sin(w * t / 0.9 + sway_phase_[3]);
  }
  const geometry::SO3 body = geometry::SO3::Exp(Eigen::Vector3d(pitch, 0.0, roll));
  const geometry::SO3 R_map_cam = geometry::SO3(R) * body;
  return geometry::SE3(R_map_cam, Eigen::Vector3d(p.x(), p.y(), options_.camera_height_m + heave));
}

}  // namespace hsdslam::synth
