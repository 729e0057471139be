// Embree ray casting of the town: colour (linear RGB radiance), z-depth, hit points and normals of
// a pinhole view, and 64-beam spinning LiDAR scans.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "synth/town.h"

// Embree's handle types, declared here so that users of this header need no Embree include.
struct RTCDeviceTy;
struct RTCSceneTy;

namespace hsdslam::synth {

struct LightOptions {
  double sun_elevation_deg = 40.0;
  double sun_azimuth_deg = 135.0;  // from east, counter-clockwise
  double sun_intensity = 0.8;
  double ambient = 0.6;
  bool shadows = true;
  void Check() const;
};

struct ViewOptions {
  double max_range_m = 250.0;  // farther hits render as sky with no depth
  bool want_geometry = false;  // also fill points and normals
};

struct View {
  cv::Mat radiance;  // CV_32FC3, RGB in [0, ~1.2]
  cv::Mat depth;     // CV_32FC1, camera z in metres, 0 = sky / beyond range
  cv::Mat points;    // CV_32FC3 map-frame hit points (want_geometry), NaN where none
  cv::Mat normals;   // CV_32FC3 map-frame unit normals facing the camera (want_geometry)
  cv::Mat albedo;    // CV_32FC3 unlit colour (want_geometry)
};

struct LidarOptions {
  int beams = 64;
  double elevation_max_deg = 2.0;
  double elevation_min_deg = -24.8;
  double azimuth_step_deg = 0.2;
  double max_range_m = 120.0;
  double min_range_m = 1.0;
  double range_noise_m = 0.0;  // Gaussian sigma on the range, seeded per scan
  void Check() const;
};

// Embree's kernels for each ISA round differently: on an AVX-512 CPU the best ISA (Embree's
// default) gave other depth, image and surface bytes than on an AVX2 one, and the SLAM figures of
// the default render moved with them (docs/BENCHMARKS.md, 2026-12-21). Capped at AVX2, every
// x86-64 CPU with AVX2 renders the same bytes.
inline constexpr const char* kEmbreeDeviceConfig = "max_isa=avx2";

class Renderer {
 public:
  // `embree_config`: rtcNewDevice's configuration string.
  Renderer(const Town& town, const LightOptions& light,
           const char* embree_config = kEmbreeDeviceConfig);
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  // Renders the view of `camera` (distortion ignored: the synthetic cameras are ideal pinholes).
  View Render(const geometry::PinholeCamera& camera, const geometry::SE3& T_map_cam,
              const ViewOptions& options) const;

  // One full revolution from `T_map_lidar` (x forward, y left, z up); points in the LiDAR frame,
  // with reflectance in [0, 1] from the surface albedo. `noise_seed` seeds the range noise.
  std::vector<Eigen::Vector4f> CastLidar(const geometry::SE3& T_map_lidar, const LidarOptions& options,
                                         uint64_t noise_seed) const;

  const Town& town() const { return town_; }

 private:
  struct DeviceDeleter {
    void operator()(RTCDeviceTy* d) const;
  };
  struct SceneDeleter {
    void operator()(RTCSceneTy* s) const;
  };
  const Town& town_;
  LightOptions light_;
  Eigen::Vector3f sun_dir_;
  std::vector<uint32_t> material_of_geometry_;
  std::unique_ptr<RTCDeviceTy, DeviceDeleter> device_;
  std::unique_ptr<RTCSceneTy, SceneDeleter> scene_;
};

}  // namespace hsdslam::synth
