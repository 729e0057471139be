#include "depth/scale_recovery.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <random>
#include <stdexcept>
#include <vector>

#include <Eigen/Eigenvalues>
#include <spdlog/spdlog.h>

#include "io/timing.h"

namespace hsdslam::depth {
namespace {

void CheckPair(const cv::Mat& depth, const cv::Mat& reference) {
  if (depth.type() != CV_32FC1 || reference.type() != CV_32FC1) {
    throw std::invalid_argument("scale: depth maps must be CV_32FC1");
  }
  if (depth.size() != reference.size()) {
    throw std::invalid_argument("scale: depth and reference differ in size");
  }
}

template <typename F>
int ForEachPair(const cv::Mat& depth, const cv::Mat& reference, double max_depth, F&& f) {
  int n = 0;
  for (int r = 0; r < depth.rows; ++r) {
    const float* d = depth.ptr<float>(r);
    const float* g = reference.ptr<float>(r);
    for (int c = 0; c < depth.cols; ++c) {
      if (!(d[c] > 0) || !(g[c] > 0) || !std::isfinite(d[c]) || !std::isfinite(g[c])) continue;
      if (max_depth > 0 && g[c] > max_depth) continue;
      f(static_cast<double>(d[c]), static_cast<double>(g[c]));
      ++n;
    }
  }
  return n;
}

// Plane through the points, normal oriented to the camera's up axis (-y).
bool PlaneFromPoints(const std::vector<Eigen::Vector3d>& pts, Eigen::Vector3d* n, double* c) {
  if (pts.size() < 3) return false;
  Eigen::Vector3d mean = Eigen::Vector3d::Zero();
  for (const auto& p : pts) mean += p;
  mean /= static_cast<double>(pts.size());
  Eigen::Matrix3d cov = Eigen::Matrix3d::Zero();
  for (const auto& p : pts) cov += (p - mean) * (p - mean).transpose();
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> es(cov);
  *n = es.eigenvectors().col(0);
  if (n->y() > 0) *n = -*n;
  *c = -n->dot(mean);
  return std::isfinite(*c);
}

struct PlaneScore {
  int inliers = 0;     // residual within the threshold
  double support = 0;  // sum of max(0, 1 - |r| / thr)
};

// The threshold scales with the plane's distance c: a relative depth error k moves a road
// point by about k * c along the normal at any range.
PlaneScore ScorePlane(const std::vector<Eigen::Vector3d>& pts, const Eigen::Vector3d& n, double c,
                      const GroundPlaneOptions& options) {
  const double thr = options.inlier_ratio * c;
  PlaneScore s;
  for (const auto& p : pts) {
    const double r = std::abs(n.dot(p) + c);
    if (r < thr) {
      ++s.inliers;
      s.support += 1 - r / thr;
    }
  }
  return s;
}

// RANSAC over three-point planes within max_normal_angle_deg of up (one-point heights with a
// fixed normal). A plane is scored by a triangular kernel of its residuals, not by its inlier
// count: the threshold is sized for a network's noise, and at that size a plane tilted across
// the road and a 0.15 m pavement holds more points within it than the road does, though fewer
// close to it (on a rendered drive's exact depth the count gave scales of 0.95-1.05, the
// kernel 0.99-1.01).
std::optional<GroundPlane> RansacGroundPlane(const std::vector<Eigen::Vector3d>& pts,
                                             const GroundPlaneOptions& options, double cos_max) {
  std::mt19937_64 rng(options.seed);
  std::uniform_int_distribution<size_t> pick(0, pts.size() - 1);
  std::optional<GroundPlane> best;
  double best_support = 0;
  for (int it = 0; it < options.iterations; ++it) {
    const Eigen::Vector3d& a = pts[pick(rng)];
    Eigen::Vector3d n(0, -1, 0);
    if (!options.fixed_normal) {
      const Eigen::Vector3d& b = pts[pick(rng)];  // one statement per draw: a fixed order
      const Eigen::Vector3d& p = pts[pick(rng)];
      n = (b - a).cross(p - a);
      if (n.norm() < 1e-12) continue;
      n.normalize();
      if (n.y() > 0) n = -n;
      if (-n.y() < cos_max) continue;  // not a ground-like plane
    }
    const double c = -n.dot(a);
    if (!(c > 0)) continue;  // the camera must be above the plane
    const PlaneScore s = ScorePlane(pts, n, c, options);
    if (!best || s.support > best_support) {
      best = GroundPlane{n, c, s.inliers, static_cast<int>(pts.size())};
      best_support = s.support;
    }
  }
  if (!best || best->inliers < options.min_inlier_fraction * static_cast<double>(pts.size())) {
    return std::nullopt;
  }
  return best;
}

// Two rounds of refitting the points within the threshold: least squares for a fitted normal,
// the median height for a fixed one. The wide inlier set averages a network's smooth depth
// distortions; a kernel-weighted refit followed the densest patch of the road instead and
// made the scale jitter more from frame to frame (docs/BENCHMARKS.md, "The ground plane is the
// road").
void RefinePlane(const std::vector<Eigen::Vector3d>& pts, const GroundPlaneOptions& options,
                 double cos_max, GroundPlane* plane) {
  for (int round = 0; round < 2; ++round) {
    const double thr = options.inlier_ratio * plane->height;
    std::vector<Eigen::Vector3d> in;
    for (const auto& p : pts) {
      if (std::abs(plane->normal.dot(p) + plane->height) < thr) in.push_back(p);
    }
    Eigen::Vector3d n = plane->normal;
    double c = 0;
    if (options.fixed_normal) {
      std::vector<double> heights;
      for (const auto& p : in) heights.push_back(p.y());
      if (heights.empty()) return;
      c = io::Median(std::move(heights));
    } else if (!PlaneFromPoints(in, &n, &c)) {
      return;
    }
    if (!(c > 0) || -n.y() < cos_max) return;
    plane->normal = n;
    plane->height = c;
  }
}

}  // namespace

ScaleMethod ParseScaleMethod(const std::string& name) {
  if (name == "none") return ScaleMethod::kNone;
  if (name == "lidar") return ScaleMethod::kLidar;
  if (name == "ground") return ScaleMethod::kGround;
  if (name == "sparse") return ScaleMethod::kSparse;
  throw std::invalid_argument("scale method must be lidar, ground, sparse or none, got '" + name +
                              "'");
}

std::string ScaleMethodName(ScaleMethod m) {
  switch (m) {
    case ScaleMethod::kNone: return "none";
    case ScaleMethod::kLidar: return "lidar";
    case ScaleMethod::kGround: return "ground";
    case ScaleMethod::kSparse: return "sparse";
  }
  return "?";
}

std::optional<double> LeastSquaresScale(const cv::Mat& depth, const cv::Mat& reference,
                                        double max_depth, int min_points) {
  CheckPair(depth, reference);
  double sdg = 0, sdd = 0;
  const int n = ForEachPair(depth, reference, max_depth, [&](double d, double g) {
    sdg += d * g;
    sdd += d * d;
  });
  if (n < min_points || !(sdd > 0)) return std::nullopt;
  return sdg / sdd;
}

std::optional<double> RelativeLeastSquaresScale(const cv::Mat& depth, const cv::Mat& reference,
                                                double max_depth, int min_points) {
  CheckPair(depth, reference);
  double sr = 0, srr = 0;
  const int n = ForEachPair(depth, reference, max_depth, [&](double d, double g) {
    const double r = d / g;
    sr += r;
    srr += r * r;
  });
  if (n < min_points || !(srr > 0)) return std::nullopt;
  return sr / srr;
}

std::optional<double> MedianRatioScale(const cv::Mat& depth, const cv::Mat& reference,
                                       double max_depth, int min_points) {
  CheckPair(depth, reference);
  std::vector<double> ratios;
  ForEachPair(depth, reference, max_depth, [&](double d, double g) { ratios.push_back(g / d); });
  if (ratios.empty() || static_cast<int>(ratios.size()) < min_points) return std::nullopt;
  return io::Median(std::move(ratios));
}

void GroundPlaneOptions::Check() const {
  if (!(0 <= band_top && band_top < band_bottom && band_bottom <= 1)) {
    throw std::invalid_argument("ground: need 0 <= band_top < band_bottom <= 1");
  }
  if (!(0 <= band_left && band_left < band_right && band_right <= 1)) {
    throw std::invalid_argument("ground: need 0 <= band_left < band_right <= 1");
  }
  if (stride < 1 || iterations < 1) throw std::invalid_argument("ground: stride, iterations >= 1");
  if (!(inlier_ratio > 0 && inlier_ratio < 1)) {
    throw std::invalid_argument("ground: inlier_ratio must be in (0, 1)");
  }
  if (!(max_normal_angle_deg > 0 && max_normal_angle_deg < 90)) {
    throw std::invalid_argument("ground: max_normal_angle_deg must be in (0, 90)");
  }
  if (!(min_inlier_fraction > 0 && min_inlier_fraction <= 1)) {
    throw std::invalid_argument("ground: min_inlier_fraction must be in (0, 1]");
  }
}

std::optional<GroundPlane> FitGroundPlane(const cv::Mat& depth,
                                          const geometry::PinholeCamera& camera,
                                          const GroundPlaneOptions& options) {
  options.Check();
  if (depth.type() != CV_32FC1) throw std::invalid_argument("ground: depth must be CV_32FC1");
  if (depth.cols != camera.width() || depth.rows != camera.height()) {
    throw std::invalid_argument("ground: depth size differs from the camera's");
  }
  std::vector<Eigen::Vector3d> pts;
  const int r0 = static_cast<int>(options.band_top * depth.rows);
  const int r1 = static_cast<int>(options.band_bottom * depth.rows);
  const int c0 = static_cast<int>(options.band_left * depth.cols);
  const int c1 = static_cast<int>(options.band_right * depth.cols);
  for (int r = r0; r < r1; r += options.stride) {
    const float* d = depth.ptr<float>(r);
    for (int c = c0; c < c1; c += options.stride) {
      if (d[c] > 0 && std::isfinite(d[c])) pts.push_back(camera.Unproject({c, r}, d[c]));
    }
  }
  if (pts.size() < 30) return std::nullopt;

  const double cos_max = std::cos(options.max_normal_angle_deg * std::numbers::pi / 180.0);
  auto plane = RansacGroundPlane(pts, options, cos_max);
  if (!plane) return std::nullopt;
  RefinePlane(pts, options, cos_max, &*plane);
  plane->inliers = ScorePlane(pts, plane->normal, plane->height, options).inliers;
  return plane;
}

std::optional<double> GroundPlaneScale(const cv::Mat& depth, const geometry::PinholeCamera& camera,
                                       double camera_height, const GroundPlaneOptions& options) {
  if (!(camera_height > 0)) throw std::invalid_argument("ground: camera height must be > 0");
  const auto plane = FitGroundPlane(depth, camera, options);
  if (!plane || !(plane->height > 0)) return std::nullopt;
  return camera_height / plane->height;
}

void AffineFitter::Add(const cv::Mat& x, const cv::Mat& reference, double max_depth) {
  CheckPair(x, reference);
  for (int r = 0; r < x.rows; ++r) {
    const float* a = x.ptr<float>(r);
    const float* g = reference.ptr<float>(r);
    for (int c = 0; c < x.cols; ++c) {
      if (!std::isfinite(a[c]) || !(g[c] > 0) || !std::isfinite(g[c])) continue;
      if (max_depth > 0 && g[c] > max_depth) continue;
      if (inverse_ && !(a[c] > 0)) continue;
      const double xv = a[c];
      const double y = inverse_ ? 1.0 / g[c] : g[c];
      n_ += 1;
      sx_ += xv;
      sy_ += y;
      sxx_ += xv * xv;
      sxy_ += xv * y;
    }
  }
}

AffineFit AffineFitter::Solve() const {
  const double det = n_ * sxx_ - sx_ * sx_;
  if (n_ < 2 || !(std::abs(det) > 1e-12 * std::max(1.0, n_ * sxx_))) {
    throw std::runtime_error("affine fit: fewer than two distinct valid points");
  }
  AffineFit f;
  f.scale = (n_ * sxy_ - sx_ * sy_) / det;
  f.shift = (sy_ - f.scale * sx_) / n_;
  f.points = static_cast<int>(n_);
  return f;
}

cv::Mat AffineFitter::Apply(const cv::Mat& x, const AffineFit& fit) const {
  if (x.type() != CV_32FC1) throw std::invalid_argument("affine fit: input must be CV_32FC1");
  cv::Mat out(x.size(), CV_32F);
  for (int r = 0; r < x.rows; ++r) {
    const float* a = x.ptr<float>(r);
    float* o = out.ptr<float>(r);
    for (int c = 0; c < x.cols; ++c) {
      const double v = fit.scale * a[c] + fit.shift;
      const double d = inverse_ ? (v > 0 ? 1.0 / v : 0.0) : v;
      o[c] = (std::isfinite(d) && d > 0) ? static_cast<float>(d) : 0.0f;
    }
  }
  return out;
}

ScaleSmoother::ScaleSmoother(int window) : window_(static_cast<size_t>(std::max(1, window))) {}

void ScaleSmoother::Add(double scale) {
  history_.push_back(scale);
  if (history_.size() > window_) history_.pop_front();
}

std::optional<double> ScaleSmoother::Current() const {
  if (history_.empty()) return std::nullopt;
  std::vector<double> v(history_.begin(), history_.end());
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 == 1 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

void ScaleRecoveryOptions::Check() const {
  if (window < 1) throw std::invalid_argument("scale: window must be >= 1");
  if (method == ScaleMethod::kGround && !(camera_height > 0)) {
    throw std::invalid_argument(
        "scale: ground-plane scale needs the camera height (the sequence does not define one; "
        "choose --scale lidar, sparse or none)");
  }
  if (!(max_depth >= 0)) throw std::invalid_argument("scale: max_depth must be >= 0");
  ground.Check();
}

ScaleRecovery::ScaleRecovery(ScaleRecoveryOptions options)
    : options_(std::move(options)), smoother_(options_.window) {
  options_.Check();
}

FrameScale ScaleRecovery::Next(cv::Mat& depth, const cv::Mat& reference,
                               const geometry::PinholeCamera& camera) {
  FrameScale fs;
  fs.method = ScaleMethodName(options_.method);
  switch (options_.method) {
    case ScaleMethod::kNone:
      fs.known = true;
      return fs;
    case ScaleMethod::kLidar:
      if (!reference.empty()) {
        fs.frame_scale = options_.lidar_fit == LidarFit::kLeastSquares
                             ? LeastSquaresScale(depth, reference, options_.max_depth)
                             : RelativeLeastSquaresScale(depth, reference, options_.max_depth);
      }
      break;
    case ScaleMethod::kSparse:
      if (!reference.empty()) fs.frame_scale = MedianRatioScale(depth, reference, options_.max_depth);
      break;
    case ScaleMethod::kGround:
      fs.frame_scale = GroundPlaneScale(depth, camera, options_.camera_height, options_.ground);
      break;
  }
  if (fs.frame_scale && std::isfinite(*fs.frame_scale) && *fs.frame_scale > 0) {
    smoother_.Add(*fs.frame_scale);
  } else {
    fs.frame_scale.reset();
  }
  const std::optional<double> current = smoother_.Current();
  fs.known = current.has_value();
  fs.applied = current.value_or(1.0);
  if (!fs.known) {
    spdlog::warn("scale ({}): no estimate for this frame and none before it", fs.method);
    return fs;
  }
  if (!fs.frame_scale) {
    spdlog::warn("scale ({}): no estimate for this frame; using {:.4f}", fs.method, fs.applied);
  }
  spdlog::debug("scale ({}): frame {} applied {:.4f}", fs.method,
                fs.frame_scale ? fmt::format("{:.4f}", *fs.frame_scale) : std::string("-"),
                fs.applied);
  depth *= fs.applied;
  return fs;
}

}  // namespace hsdslam::depth
