// Frame-to-model tracking: joint point-to-plane ICP and photometric alignment of a live RGB-D
// frame against the model prediction rendered at the previous pose (ALGORITHMS.md section 7).
#pragma once

#include <array>
#include <string>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "dense/fusion.h"
#include "dense/prediction.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::dense {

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
  // Huber threshold of the point-to-plane rows (metres); 0 = plain least squares (EF). On 7-Scenes
  // 0-599: ATE 0.0344 m without, 0.0313 m at 0.01, 0.0295 / 0.0293 / 0.0292 m at 5 / 4 / 3 mm.
  float icp_huber_m = 0.005f;
  // E = sum r_icp^2 + w_rgb * sum huber(r_rgb), intensities in [0, 1]. This is one consistent
  // cost; ElasticFusion's code instead scales the ICP Hessian by w^2 but its gradient by w. The
  // photometric term keeps geometrically degenerate scenes (flat walls, corridors) from sliding;
  // `hsdslam dense` turns it off by default, because on 7-Scenes (colour not registered to depth)
  // and on the rendered drives (exposure drift, vignetting, blur) it biased the pose, having no
  // brightness model (7-Scenes ATE 0.0429 m at 0.1, 0.0347 m at 0; docs/BENCHMARKS.md).
  float w_rgb = 0.1f;
  float rgb_huber = 0.1f;
  float rgb_max_depth_diff_m = 0.07f;  // occlusion gate between warped and model depth
  bool rotation_prealign = false;      // rotation-only photometric alignment at level 2 first
  // Live points from the bilateral-filtered depth (EF) or the raw depth. The filter biases points
  // on slanted planes (depth is not linear in the pixel), so raw is the default; normals always
  // come from the filtered depth.
  bool filtered_live_vertices = false;
  // Failure detection (evaluated at full resolution after the last iteration).
  float min_inlier_fraction = 0.05f;  // ICP inliers / image pixels
  float max_icp_rms_m = 0.03f;
  double max_cov_diag = 1e-3;  // of the inverse Gauss-Newton Hessian
  float max_translation_jump_m = 0.3f;  // from the initial pose
  float max_rotation_jump_deg = 30.0f;
  void Check() const;
};

struct TrackingResult {
  geometry::SE3 T_world_cam;
  bool ok = false;
  std::string failure;  // empty when ok
  int icp_inliers = 0;
  int rgb_inliers = 0;
  double icp_rms = 0.0;  // metres
  double rgb_rms = 0.0;  // intensity units
  double max_cov_diag = 0.0;
  int iterations = 0;  // Gauss-Newton steps taken over all levels
};

using Vec6 = Eigen::Matrix<double, 6, 1>;

// Point-to-plane residual n_m . (T v_live - v_m) and its Jacobian with respect to a left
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

 private:
  TrackerOptions options_;
};

}  // namespace hsdslam::dense
