// Frame-to-model tracking: joint point-to-plane ICP and photometric alignment of a live RGB-D
// frame against the model prediction rendered at the previous pose (the tracking of
// ElasticFusion: Whelan et al., RSS 2015 and IJRR 2016).
#pragma once

#include <Eigen/Core>
#include <array>
#include <opencv2/core.hpp>
#include <string>

#include "dense/fusion.h"
#include "dense/prediction.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "io/depth_noise.h"

namespace hsdslam::dense {

// Directions of the pose the model does not pin down: the eigenvectors of the plain Gauss-Newton
// Hessian at the initial pose whose eigenvalue is below 1 / max_cov_diag (forward along a street
// of network depth, along a corridor). kReject fails the frame (kPoorlyConstrained, as EF does);
// kKeepInitial refines the other directions only and keeps the initial pose along these
// (degeneracy-aware solving, Zhang, Kaess and Singh, ICRA 2016). Meant for an initial pose that
// was measured elsewhere (the sparse tracker's), not for a motion prediction.
enum class DegenerateDirections { kReject, kKeepInitial };

struct TrackerOptions {
  std::array<int, 3> iterations{10, 5, 4};  // pyramid level 0 (full) .. 2 (quarter resolution)
  // A level ends early once a Gauss-Newton step |xi| (metres, radians) is below this; 0 = fixed
  // count (EF). On 7-Scenes 0-599 1e-3 and 3e-4 gave the same ATE (0.035 m), better than 1e-5
  // (0.043 m, ~17 of 19 steps per frame) at about a third of the tracking time.
  double convergence_eps = 1e-3;
  // ICP association gates; the distance is max(abs, rel * depth) so it can scale outdoors (5 % of
  // the depth beyond 2 m lets a car's forward motion pull far structure into the gate).
  float icp_max_dist_m = 0.10f;
  float icp_max_dist_rel = 0.05f;
  float icp_max_angle_deg = 20.0f;
  // The live depth's noise: each point-to-plane row is whitened by sigma(z) of its live point, so
  // that far, coarse points of network depth do not dominate and the thresholds below read in
  // standard deviations. The default (5 mm everywhere) keeps the metric behaviour tuned on
  // 7-Scenes; the apps set the depth source's model.
  io::DepthNoiseModel noise = io::DepthNoiseModel::Constant(0.005);
  // Huber threshold of the whitened point-to-plane rows (in sigmas); 0 = plain least squares (EF).
  // On 7-Scenes 0-599 (metric, before whitening): ATE 0.0344 m without, 0.0313 m at 0.01 m,
  // 0.0295 / 0.0293 / 0.0292 m at 5 / 4 / 3 mm.
  float icp_huber_sigma = 1.0f;
  // E = sum r_icp^2 + w_rgb * sum huber(r_rgb), intensities in [0, 1]. This is one consistent
  // cost; ElasticFusion's code instead scales the ICP Hessian by w^2 but its gradient by w. The
  // photometric term keeps geometrically degenerate scenes (flat walls, corridors) from sliding,
  // but it is off by default (ElasticFusion uses 0.1): on 7-Scenes (colour not registered to depth)
  // and on the rendered drives (exposure drift, vignetting, blur) it biased the pose, having no
  // brightness model (7-Scenes ATE 0.0429 m at 0.1, 0.0347 m at 0; docs/BENCHMARKS.md).
  float w_rgb = 0.0f;
  float rgb_huber = 0.1f;
  float rgb_max_depth_diff_m = 0.07f;  // occlusion gate between warped and model depth
  bool rotation_prealign = false;      // rotation-only photometric alignment at level 2 first
  // Live points from the bilateral-filtered depth (EF) or the raw depth. The filter biases points
  // on slanted planes (depth is not linear in the pixel), so raw is the default; normals always
  // come from the filtered depth.
  bool filtered_live_vertices = false;
  // Failure detection (evaluated at full resolution after the last iteration).
  float min_inlier_fraction = 0.05f;  // ICP inliers / image pixels
  float min_inlier_share = 0.0f;      // ICP inliers / live pixels with a vertex in the image
  float max_icp_rms_sigma = 6.0f;     // RMS of the whitened ICP residuals (30 mm at 5 mm)
  // The result must not raise the joint cost (see TrackingCost) of the initial pose; otherwise
  // the initial pose was at least as good and tracking reports a failure (kCostNotLower). Meant
  // for an initial pose measured elsewhere (the sparse tracker's), not for a motion prior.
  bool require_lower_cost = false;
  double max_cov_diag = 1e-3;  // of the inverse Gauss-Newton Hessian
  // Once the coarse levels are done, the full-resolution covariance is measured before the
  // full-resolution steps (most of the cost): above this factor times max_cov_diag the frame is
  // refused there (kPoorlyConstrained), since those steps cannot pin down what the depth does not.
  // 0 = off (the check then costs nothing). The depth source's default is
  // dense::DefaultEarlyRefusalCovFactor (2 for network-like depth, off otherwise).
  double early_refusal_cov_factor = 0.0;
  // The same for the jump gates: a frame the coarse levels moved from the initial pose by more
  // than this factor times max_translation_jump_m or max_rotation_jump_deg is refused there
  // (kJump), without an evaluation. 0 = off; the source's default is
  // dense::DefaultEarlyRefusalJumpFactor (2 for network-like depth, off otherwise).
  double early_refusal_jump_factor = 0.0;
  // A direction is also degenerate when the model pins it down much less than the best pinned
  // one: its eigenvalue of the plain Hessian, rotations scaled by the points' range so that both
  // read as point displacement (RelativeInformation), below this share of the largest. 0 = off.
  // The gate above is absolute (metres^2 of plain least squares): a wide frame of many points
  // passes it even where a flat road along a blank wall leaves the forward motion to a few.
  double min_relative_information = 0.0;
  DegenerateDirections degenerate_directions = DegenerateDirections::kReject;
  float max_translation_jump_m = 0.3f;  // from the initial pose
  float max_rotation_jump_deg = 30.0f;
  void Check() const;
};

// Why tracking failed (kNone when it succeeded).
enum class TrackingFailure {
  kNone,
  kBadInput,           // sizes differ, or too few valid depth pixels
  kSparseModel,        // the model prediction covers too few pixels
  kFewInliers,         // too few ICP inliers, or too small a share of the live points
  kLargeResidual,      // whitened ICP RMS above the gate
  kPoorlyConstrained,  // covariance above the gate
  kJump,               // moved too far from the initial pose
  kNonFinite,
  kCostNotLower,  // the alignment did not lower the cost of the initial pose
};
std::string TrackingFailureName(TrackingFailure f);

struct TrackingResult {
  geometry::SE3 T_world_cam;
  bool ok = false;
  TrackingFailure why = TrackingFailure::kNone;
  std::string failure;  // empty when ok
  int icp_inliers = 0;
  int rgb_inliers = 0;
  int live_points = 0;                 // live pixels with a vertex projecting into the model image
  double icp_rms = 0.0;                // metres
  double icp_rms_sigma = 0.0;          // whitened
  // Joint cost at the initial and the final pose (cost_init with require_lower_cost only; both 0
  // for a frame refused before the full-resolution steps).
  double cost_init = 0.0, cost = 0.0;
  double rgb_rms = 0.0;                // intensity units
  double max_cov_diag = 0.0;           // within the refined directions
  double relative_information = 0.0;   // RelativeInformation of the final pose's plain Hessian
  int constrained_directions = 6;      // < 6 only with DegenerateDirections::kKeepInitial
  int iterations = 0;                  // Gauss-Newton steps taken over all levels
};

using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6 = Eigen::Matrix<double, 6, 6>;

// The range r = sqrt(tr H_rot / tr H_trans) of a point-to-plane Hessian over xi = [rho; omega]
// (a rotation moves a point at range r by r x angle), and S = diag(1, 1, 1, 1/r, 1/r, 1/r), so
// that S H S is the information over displacements of the points in metres along each direction.
Vec6 RangeScaling(const Mat6& H);
// The smallest over the largest eigenvalue of S H S (1 = every direction equally pinned down, 0 =
// a direction free); 0 when H is not finite or has no information.
double RelativeInformation(const Mat6& H);

// The rows the tracker's inner loop runs (in float) and the tests check (in double): the
// point-to-plane residual of a live point p already in the model camera frame, and the Jacobian
// of a left increment T <- Exp(xi) T, xi = [rho; omega].
template <typename S>
inline S IcpRow(const S p[3], const S v_model[3], const S n_model[3], S J[6]) {
  J[0] = n_model[0];
  J[1] = n_model[1];
  J[2] = n_model[2];
  J[3] = p[1] * n_model[2] - p[2] * n_model[1];
  J[4] = p[2] * n_model[0] - p[0] * n_model[2];
  J[5] = p[0] * n_model[1] - p[1] * n_model[0];
  return n_model[0] * (p[0] - v_model[0]) + n_model[1] * (p[1] - v_model[1]) +
         n_model[2] * (p[2] - v_model[2]);
}

// Jacobian of a photometric residual I_model(pi(p)) - i_live at p (model camera frame), given
// the model image's gradient (gx, gy) at the projection.
template <typename S>
inline void PhotometricRow(const S p[3], S gx, S gy, S fx, S fy, S J[6]) {
  const S iz = S(1) / p[2];
  const S jx = gx * fx * iz, jy = gy * fy * iz;
  const S jz = -(jx * p[0] + jy * p[1]) * iz;  // dr/dp = (jx, jy, jz)
  J[0] = jx;
  J[1] = jy;
  J[2] = jz;
  J[3] = p[1] * jz - p[2] * jy;
  J[4] = p[2] * jx - p[0] * jz;
  J[5] = p[0] * jy - p[1] * jx;
}

// Huber cost rho(r) = r^2 inside delta, 2 delta |r| - delta^2 outside (delta <= 0: r^2), and the
// IRLS weight w with d rho / dr = 2 w r.
template <typename S>
inline S HuberCost(S r, S delta, S* weight) {
  const S a = r < S(0) ? -r : r;
  if (!(delta > S(0)) || a <= delta) {
    *weight = S(1);
    return r * r;
  }
  *weight = delta / a;
  return S(2) * delta * a - delta * delta;
}

// Point-to-plane residual n_m . (T v_live - v_m) and its Jacobian (IcpRow) with respect to a left
// increment T <- Exp(xi) T, xi = [rho; omega].
double IcpResidual(const geometry::SE3& T_model_live, const Eigen::Vector3d& v_live,
                   const Eigen::Vector3d& v_model, const Eigen::Vector3d& n_model, Vec6* J);

// Photometric residual I_model(pi(T v_live)) - i_live with the Jacobian of the same left increment.
// `gx`, `gy` are the gradient images of I_model (see ImageGradients), bilinearly sampled. False
// when the point projects outside the image or onto an invalid (NaN) sample.
bool PhotometricResidual(const geometry::SE3& T_model_live, const Eigen::Vector3d& v_live,
                         double i_live, const cv::Mat& model_intensity, const cv::Mat& gx,
                         const cv::Mat& gy, const geometry::PinholeCamera& camera, double* r,
                         Vec6* J);

// 3x3 smoothed central differences (Sobel / 8); NaN where any neighbour is NaN or at the border.
void ImageGradients(const cv::Mat& intensity, cv::Mat* gx, cv::Mat* gy);

// The joint cost of a pose at full resolution, the one Gauss-Newton lowers:
//   E = sum_icp huber(r / sigma(z_live)) + w_rgb sum_rgb huber(r_rgb)
// over the associated pixels, and every other live pixel (a vertex that misses the gates or the
// model) counts as a residual at the gate (a truncated cost: the same pixels count at every pose,
// so costs at two poses compare). gradient = dE/dxi / 2 and hessian (Gauss-Newton, IRLS weights)
// are those of the left increment, so a step is -hessian^-1 gradient.
struct TrackingCost {
  double cost = 0.0;
  Vec6 gradient = Vec6::Zero();
  Mat6 hessian = Mat6::Zero();
  int icp_inliers = 0, rgb_inliers = 0, live_points = 0;
};

class FrameToModelTracker {
 public:
  explicit FrameToModelTracker(TrackerOptions options = {});
  const TrackerOptions& options() const { return options_; }

  // Aligns `live` to `model` (rendered at T_world_model) starting from T_world_init (the previous
  // pose, or a guess from elsewhere such as a sparse tracker). Never throws on bad data: failure
  // is reported in the result, with T_world_cam = T_world_init.
  TrackingResult Track(const InputFrame& live, const ModelPrediction& model,
                       const geometry::SE3& T_world_model, const geometry::SE3& T_world_init,
                       const geometry::PinholeCamera& camera) const;

  // The cost Track minimises, at T_world_cam (full resolution, the same code). Throws
  // std::invalid_argument when the sizes differ.
  TrackingCost Evaluate(const InputFrame& live, const ModelPrediction& model,
                        const geometry::SE3& T_world_model, const geometry::SE3& T_world_cam,
                        const geometry::PinholeCamera& camera) const;

 private:
  TrackerOptions options_;
};

}  // namespace hsdslam::dense
