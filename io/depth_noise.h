// The per-pixel noise of a depth map: sigma(z), the standard deviation of a depth measurement at
// range z, stated by each depth source and read by the dense half (fusion gates and weights,
// tracking residual whitening). One quadratic in z covers the usual models:
//   structured light (Kinect v1, Nguyen et al. 2012): 0.0012 + 0.0019 (z - 0.4)^2
//   stereo: z^2 sigma_d / (f b)
//   monocular network: k z (relative; k about the network's AbsRel)
//   LiDAR: a small constant; exact (rendered, ground-truth) depth: the surfel footprint's share,
//   relative with a small k.
#pragma once

#include <string>

namespace hsdslam::io {

// kFromSource: not a model but a placeholder in a configuration: "whatever the depth source
// states" (dense::ResolveDepthNoise fills it in); Check() rejects it, so it never reaches a run.
enum class DepthNoiseKind { kConstant, kStructuredLight, kStereo, kRelative, kExact, kFromSource };
std::string DepthNoiseKindName(DepthNoiseKind kind);

struct DepthNoiseModel {
  DepthNoiseKind kind = DepthNoiseKind::kRelative;
  // sigma(z) = max(floor, c0 + c1 z + c2 z^2), metres.
  double c0 = 0.0, c1 = 0.01, c2 = 0.0;
  double floor = 1e-3;

  double Sigma(double z) const;
  float SigmaF(float z) const {
    const float s =
        static_cast<float>(c0) + z * (static_cast<float>(c1) + z * static_cast<float>(c2));
    return s > static_cast<float>(floor) ? s : static_cast<float>(floor);
  }
  // Throws std::invalid_argument unless the floor is positive and sigma grows with z >= 0.
  void Check() const;
  // e.g. "relative k=0.05" or "stereo sigma_d=0.25px fb=386"
  std::string Describe() const;

  static DepthNoiseModel Constant(double sigma_m);
  static DepthNoiseModel StructuredLight();  // Kinect v1
  static DepthNoiseModel Stereo(double disparity_sigma_px, double focal_times_baseline_px_m);
  static DepthNoiseModel Relative(double k, double floor_m = 1e-3);
  // Exact depth: what remains is how well a surfel disc (radius sqrt(2) z / f, about 0.4 % of z at
  // 620 px) stands for the surface: 0.5 % of z, at least 5 mm.
  static DepthNoiseModel Exact(double k = 0.005, double floor_m = 0.005);
  static DepthNoiseModel FromSource();
  bool IsFromSource() const { return kind == DepthNoiseKind::kFromSource; }
};

}  // namespace hsdslam::io
