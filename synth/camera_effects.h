// What a real camera and a monocular depth network add to the exact rendering: motion blur,
// exposure and white-balance drift, vignetting, sensor noise; and network-like depth errors.
#pragma once

#include <cstdint>

#include <opencv2/core.hpp>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::synth {

struct RealismOptions {
  double read_noise = 1.5;        // Gaussian sigma in grey levels (of 255)
  double shot_noise = 0.12;       // sigma^2 grows by shot_noise * level (photon noise)
  double exposure_drift = 0.08;   // amplitude of the smooth relative gain drift
  double white_balance_drift = 0.03;  // amplitude of the red/blue gain drift
  double vignetting = 0.25;       // darkening at the image corners (1 - v r^2)
  double shutter_s = 0.004;       // motion blur over this exposure time (0 = sharp)
  double lidar_range_noise_m = 0.01;
  // Everything off: the exact images used by the consistency checks.
  static RealismOptions Clean();
  bool IsClean() const;
  void Check() const;
};

// Turns radiance (CV_32FC3 RGB) into an 8-bit BGR image at time `t`. `depth` (0 = sky) and
// `T_now_open` (the camera at shutter opening, seen from the camera now) drive the motion blur.
// `seed` and `stream` make the noise deterministic per frame and camera.
cv::Mat FormImage(const cv::Mat& radiance, const cv::Mat& depth, const geometry::PinholeCamera& camera,
                  const geometry::SE3& T_now_open, double t, const RealismOptions& options,
                  uint64_t seed, uint64_t stream);

struct PredictedDepthOptions {
  double scale_error = 0.08;     // one global scale per sequence, uniform in [1 - e, 1 + e]
  double distortion = 0.06;      // amplitude of a smooth low-frequency multiplicative field
  double edge_blur_px = 2.5;     // Gaussian sigma of the inverse-depth blur at 1241 px width
  double range_error = 0.03;     // relative error (std of a smooth field) at 20 m, linear in range
  double max_depth_m = 80.0;     // farther predictions are clamped here
  void Check() const;
};

// The global scale of the predicted depth for a sequence seed.
double PredictedDepthScale(const PredictedDepthOptions& options, uint64_t seed);

// Network-like depth (CV_32FC1, 0 where the true depth is 0) from the true depth of frame `frame`.
cv::Mat PredictDepth(const cv::Mat& depth, const PredictedDepthOptions& options, uint64_t seed,
                     size_t frame);

}  // namespace hsdslam::synth
