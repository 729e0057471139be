// Metric scale for up-to-scale depth (a network's output): from LiDAR returns, from a ground plane
// and the known camera height, or from the median ratio to sparse metric points; per frame and
// smoothed over a window. Also a global affine fit for inverse-depth models.
#pragma once

#include <cstdint>
#include <deque>
#include <optional>
#include <string>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "geometry/pinhole_camera.h"

namespace hsdslam::depth {

enum class ScaleMethod { kNone, kLidar, kGround, kSparse };
// How --scale lidar fits: the plain least-squares formula, or its relative-error form.
enum class LidarFit { kLeastSquares, kRelative };
ScaleMethod ParseScaleMethod(const std::string& name);
std::string ScaleMethodName(ScaleMethod m);

// s minimising sum (s*d - d_ref)^2 over pixels where both are > 0 (and d_ref <= max_depth when
// max_depth > 0): s = sum(d*d_ref) / sum(d^2). nullopt with fewer than min_points pairs.
std::optional<double> LeastSquaresScale(const cv::Mat& depth, const cv::Mat& reference,
                                        double max_depth = 0.0, int min_points = 20);

// s minimising the relative squared error sum ((s*d - d_ref) / d_ref)^2:
// s = sum(d/d_ref) / sum((d/d_ref)^2). Weighs near and far returns alike, as AbsRel does.
std::optional<double> RelativeLeastSquaresScale(const cv::Mat& depth, const cv::Mat& reference,
                                                double max_depth = 0.0, int min_points = 20);

// median(d_ref / d) over the same pixels.
std::optional<double> MedianRatioScale(const cv::Mat& depth, const cv::Mat& reference,
                                       double max_depth = 0.0, int min_points = 20);

struct GroundPlaneOptions {
  // The lower half, full width: a wide band averages smooth depth distortions (measured on
  // rendered network-like depth; see docs/BENCHMARKS.md), RANSAC drops the kerbs and cars.
  double band_top = 0.5;      // fraction of the image height where the band starts
  double band_bottom = 1.0;   // ... and ends
  double band_left = 0.0;     // fraction of the width
  double band_right = 1.0;
  int stride = 4;             // sample every stride-th pixel in both directions
  int iterations = 200;
  double inlier_ratio = 0.06;   // inlier distance as a fraction of the plane's distance
  double max_normal_angle_deg = 15.0;  // from the camera's up axis (0, -1, 0)
  double min_inlier_fraction = 0.2;    // of the band samples
  // Take the normal as the camera's up axis instead of fitting it: the height is then the median
  // of the inliers' heights. Robust to smooth depth distortions (a fitted plane tilts with them
  // and extrapolating it to the camera amplifies the error) but assumes a level camera.
  bool fixed_normal = false;
  uint64_t seed = 7;
  void Check() const;
};

struct GroundPlane {
  Eigen::Vector3d normal;  // unit, pointing up (y < 0), camera frame
  double height = 0;       // distance of the camera centre from the plane, in depth units
  int inliers = 0;
  int samples = 0;
};

// RANSAC plane on the back-projected band, scored by a triangular kernel of the residuals (so
// a plane tilted across road and pavement loses to the road), refined by least squares on the
// inliers.
std::optional<GroundPlane> FitGroundPlane(const cv::Mat& depth,
                                          const geometry::PinholeCamera& camera,
                                          const GroundPlaneOptions& options);

// camera_height / estimated height.
std::optional<double> GroundPlaneScale(const cv::Mat& depth, const geometry::PinholeCamera& camera,
                                       double camera_height, const GroundPlaneOptions& options);

// Scale and shift with 1/d_ref ~ scale * x + shift, where x is the raw inverse-depth-like output
// (inverse = true) or d_ref ~ scale * x + shift (inverse = false); least squares over the valid
// pixels of all frames given. Applying: depth = 1 / (scale * x + shift) for inverse models.
struct AffineFit {
  double scale = 1.0;
  double shift = 0.0;
  int points = 0;
};
class AffineFitter {
 public:
  explicit AffineFitter(bool inverse) : inverse_(inverse) {}
  void Add(const cv::Mat& x, const cv::Mat& reference, double max_depth = 0.0);
  // Throws std::runtime_error with fewer than 2 distinct points.
  AffineFit Solve() const;
  // Depth map from the raw output with the fit; non-positive results become 0.
  cv::Mat Apply(const cv::Mat& x, const AffineFit& fit) const;

 private:
  bool inverse_;
  double n_ = 0, sx_ = 0, sy_ = 0, sxx_ = 0, sxy_ = 0;
};

// Median of the last `window` accepted scales; frames without a scale reuse the history.
class ScaleSmoother {
 public:
  explicit ScaleSmoother(int window);
  void Add(double scale);
  std::optional<double> Current() const;

 private:
  size_t window_;
  std::deque<double> history_;
};

struct ScaleRecoveryOptions {
  ScaleMethod method = ScaleMethod::kNone;
  int window = 1;                // 1 = per-frame scale
  double camera_height = 0.0;    // metres; needed by kGround
  double max_depth = 80.0;       // reference depths beyond are not used (LiDAR/sparse)
  // Relative by default: on the KITTI raw frames it beats median scaling where the plain
  // formula (the paper's l2 fit, which far returns dominate) does not; see docs/BENCHMARKS.md.
  LidarFit lidar_fit = LidarFit::kRelative;
  GroundPlaneOptions ground;
  void Check() const;
};

struct FrameScale {
  std::optional<double> frame_scale;  // this frame's own estimate
  double applied = 1.0;               // smoothed (or last known) scale multiplied in
  bool known = false;  // false: no frame so far gave a scale; the depth was left unscaled
  std::string method;
};

// Stateful per sequence: call Next() once per frame in order.
class ScaleRecovery {
 public:
  explicit ScaleRecovery(ScaleRecoveryOptions options);
  // `reference` is the sparse/dense metric depth (LiDAR or sparse points) for kLidar/kSparse; may
  // be empty for kGround/kNone. Scales `depth` in place and returns what was done; with no scale
  // known yet (known = false) `depth` is left as it is and the caller must not treat it as metric.
  FrameScale Next(cv::Mat& depth, const cv::Mat& reference, const geometry::PinholeCamera& camera);
  const ScaleRecoveryOptions& options() const { return options_; }

 private:
  ScaleRecoveryOptions options_;
  ScaleSmoother smoother_;
};

}  // namespace hsdslam::depth
