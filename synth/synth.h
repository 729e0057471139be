// Rendered driving sequences with complete ground truth, written in the KITTI odometry layout:
// DIR/sequences/00/{image_0..3, depth, predicted_depth, velodyne, calib.txt, times.txt,
// surface.ply, synth.json} and DIR/poses/00.txt.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "synth/camera_effects.h"
#include "synth/renderer.h"
#include "synth/route.h"
#include "synth/town.h"

namespace hsdslam::synth {

struct SynthOptions {
  Preset preset = Preset::kLoop;
  size_t frames = 0;  // 0: the preset's default
  uint64_t seed = 1;
  int width = 1241, height = 376;
  double baseline_m = 0.54;
  bool lidar = true;
  bool shadows = true;
  RealismOptions realism;
  PredictedDepthOptions predicted;
  LidarOptions lidar_options;
  double surface_voxel_m = 0.05;  // ground-truth surface: one point per voxel
  double surface_range_m = 40.0;  // of every surface seen within this range
  int surface_every = 5;          // from every k-th frame's depth
  int png_compression = 1;        // zlib level 0-9: fast writing matters more than size here
  void Check() const;
  std::string ToJson() const;
};

struct SynthFrame {
  size_t index = 0;
  double time = 0;
  geometry::SE3 T_world_cam;     // relative to the first frame (poses/00.txt)
  cv::Mat left_bgr, right_bgr;   // CV_8UC3
  cv::Mat left_gray, right_gray; // CV_8UC1
  cv::Mat depth;                 // CV_32FC1 metres, 0 = sky
  cv::Mat right_depth;           // CV_32FC1 of the right camera (with_right)
  cv::Mat predicted_depth;       // CV_32FC1
  std::vector<Eigen::Vector4f> lidar;  // LiDAR frame
  View left_view;                // the exact rendering of the left camera
};

// The scene of one sequence: town, route, renderer; frames render independently and identically
// whatever the order or thread count.
class SynthScene {
 public:
  explicit SynthScene(const SynthOptions& options);
  size_t NumFrames() const { return route_.NumFrames(); }
  double FrameTime(size_t i) const { return route_.FrameTime(i); }
  geometry::PinholeCamera Camera() const { return camera_; }
  // Left camera to the world of poses/00.txt (the first left camera).
  geometry::SE3 T_world_cam(size_t i) const;
  geometry::SE3 T_map_cam(size_t i) const { return route_.T_map_cam(FrameTime(i)); }
  geometry::SE3 T_world_map() const { return T_world_map_; }
  // Right camera in the left camera's frame: +baseline along x.
  geometry::SE3 T_left_right() const;
  // LiDAR (x forward, y left, z up) to left camera: the `Tr` of calib.txt.
  static geometry::SE3 T_cam_lidar();

  SynthFrame RenderFrame(size_t i, bool with_right = true, bool with_lidar = true,
                         bool want_geometry = false) const;

  const Route& route() const { return route_; }
  const Town& town() const { return town_; }
  const Renderer& renderer() const { return *renderer_; }
  const SynthOptions& options() const { return options_; }

 private:
  SynthOptions options_;
  Route route_;
  Town town_;
  std::unique_ptr<Renderer> renderer_;
  geometry::PinholeCamera camera_;
  geometry::SE3 T_world_map_;
};

struct SynthSummary {
  size_t frames = 0;
  size_t surface_points = 0;
  double path_length_m = 0;
  double seconds = 0;
};

// Renders and writes the whole sequence. Refuses (std::runtime_error) a non-empty `out` that is
// not a previous synth output; a previous output is replaced entirely.
SynthSummary WriteSynthSequence(const std::filesystem::path& out, const SynthOptions& options,
                                const std::function<void(size_t done, size_t total)>& progress = {});

// True when `dir` holds a sequence written by WriteSynthSequence.
bool IsSynthOutput(const std::filesystem::path& dir);

}  // namespace hsdslam::synth
