// Surfel splatting: renders the map from a pose into vertex, normal, colour, confidence, radius,
// creation-time and surfel-index maps (the model prediction used by tracking and fusion).
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>
#include <opencv2/core.hpp>

#include "dense/surfel_map.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::dense {

struct PredictionOptions {
  TimeFilter mode = TimeFilter::kActive;
  // Only surfels with at least this confidence (SurfelMapOptions::c_stable = stable only).
  float min_confidence = 0.0f;
  float min_depth = 0.05f;
  float max_depth = 80.0f;
  // Cap of a disc's screen half-extent; near surfels would otherwise cover huge areas.
  int max_footprint_px = 16;
  // Skip blocks and surfels hidden behind what nearer blocks already drew (16x16-pixel tiles).
  // Same result as without, except that single-pixel gaps between drawn pixels of a row do not
  // show what lies far behind them.
  bool occlusion_culling = true;
  void Check() const;
};

// All maps are in the camera frame of the rendering pose; invalid pixels hold NaN (vertex,
// normal, intensity), 0 (confidence, radius), -1 (t0) and kNoSurfel (index).
struct ModelPrediction {
  int width = 0, height = 0;
  cv::Mat vertex;                   // CV_32FC3: the ray-disc intersection
  cv::Mat normal;                   // CV_32FC3
  cv::Mat color;                    // CV_8UC3 BGR
  cv::Mat intensity;                // CV_32F in [0, 1] (luma of the colour)
  cv::Mat confidence;               // CV_32F
  cv::Mat radius;                   // CV_32F
  cv::Mat t0;                       // CV_32S
  std::vector<SurfelHandle> index;  // row-major, one per pixel
  size_t blocks_visited = 0;
  size_t surfels_visited = 0;  // surfels splatted (in front, passing the filters)
  size_t blocks_occluded = 0;  // blocks in the frustum skipped as hidden behind nearer ones
  size_t ValidPixels() const;
  SurfelHandle IndexAt(int x, int y) const { return index[static_cast<size_t>(y) * width + x]; }
};

// Splats every surfel passing the filters as a disc of its radius, depth-tested per pixel. A pixel
// is covered when its ray hits the disc's plane within the radius (exact disc footprint); the
// vertex is that intersection. Blocks go nearest first in waves; a block or surfel wholly behind
// the depth already drawn over its screen rectangle is skipped (see occlusion_culling).
// Deterministic: bands of rows in parallel, blocks in a fixed order.
// The camera must be undistorted (the dense module works on rectified images).
ModelPrediction Predict(const SurfelMap& map, const geometry::PinholeCamera& camera,
                        const geometry::SE3& T_world_cam, int now,
                        const PredictionOptions& options);

// The same splatting with buffers kept between calls: predicting into the same `out` again (same
// image size) allocates nothing large. Fresh multi-megabyte buffers on every frame cost page
// faults that were about half of the prediction time.
class Predictor {
 public:
  void Predict(const SurfelMap& map, const geometry::PinholeCamera& camera,
               const geometry::SE3& T_world_cam, int now, const PredictionOptions& options,
               ModelPrediction* out);

 private:
  struct Splat {
    SurfelHandle handle;
    Eigen::Vector3f p;  // camera frame
    Eigen::Vector3f n;  // camera frame
    float r2;
    int u0, u1, v0, v1;  // inclusive pixel bounds
  };
  // A block's bounds seen from the camera: the nearest depth and a conservative pixel rectangle.
  struct BlockView {
    uint32_t block;
    float z_min;
    int u0, u1, v0, v1;
  };
  std::vector<float> ray_x_, zbuf_, depth_, tile_far_, tile_far_dilated_;
  std::vector<uint8_t> tile_dirty_;
  std::vector<BlockView> views_;
  std::vector<uint32_t> wave_;
  std::vector<std::vector<Splat>> splats_;
  std::vector<std::vector<const Splat*>> band_splats_;
};

}  // namespace hsdslam::dense
