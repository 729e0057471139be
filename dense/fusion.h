// Input preprocessing (depth range cut, bilateral filter, vertex/normal maps) and the fusion of
// one RGB-D frame into the surfel map (ElasticFusion-style: Whelan et al., RSS 2015,
// after the point-based fusion of Keller et al., 3DV 2013).
#pragma once

#include <opencv2/core.hpp>

#include "dense/prediction.h"
#include "dense/surfel_map.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "io/depth_noise.h"

namespace hsdslam::dense {

struct PreprocessOptions {
  // Depth outside [min_depth, max_depth] is dropped. The default suits predicted outdoor depth
  // (KITTI-like, up to 80 m); ElasticFusion's indoor default is 3 m.
  float min_depth = 0.3f;
  float max_depth = 80.0f;
  // Bilateral filter of the copy used for normals and radii (EF: 13x13, 4.5 px, 30 mm).
  int bilateral_radius = 3;
  float bilateral_sigma_space_px = 4.5f;
  float bilateral_sigma_range_m = 0.03f;
  void Check() const;
};

// One preprocessed frame; all maps are in its own camera frame. Invalid: depth 0, NaN vectors.
struct InputFrame {
  cv::Mat depth;            // CV_32F metres, raw after the range cut (positions come from it)
  cv::Mat depth_filtered;   // CV_32F metres, bilateral-filtered (normals and radii)
  cv::Mat vertex;           // CV_32FC3 from the raw depth
  cv::Mat vertex_filtered;  // CV_32FC3 from the filtered depth (tracking)
  cv::Mat normal;           // CV_32FC3 from the filtered depth, facing the camera
  cv::Mat intensity;        // CV_32F in [0, 1]
  cv::Mat color;            // CV_8UC3 BGR
  size_t valid_pixels = 0;  // pixels with a vertex and a normal
};

// `image` is CV_8UC3 BGR or CV_8UC1 grey; `depth` CV_32F metres (0 / NaN / inf = invalid), same
// size as the camera. Throws std::invalid_argument on mismatched sizes or types.
InputFrame Preprocess(const cv::Mat& image, const cv::Mat& depth,
                      const geometry::PinholeCamera& camera, const PreprocessOptions& options);

// Vertex map of a depth map (NaN where the depth is not positive).
void ComputeVertexMap(const cv::Mat& depth, const geometry::PinholeCamera& camera, cv::Mat* vertex);
// Vertex and normal maps of a depth map (central differences, normals facing the camera).
void ComputeVertexNormalMaps(const cv::Mat& depth, const geometry::PinholeCamera& camera,
                             cv::Mat* vertex, cv::Mat* normal);

struct FusionOptions {
  // The depth source's noise, sigma(z). Gates are gate_sigmas standard deviations of the
  // difference between a surfel and a measurement (sqrt(1/info + sigma(z)^2)), and never tighter
  // than the metric floors below; averages weight each measurement by alpha / sigma(z)^2.
  io::DepthNoiseModel noise = io::DepthNoiseModel::Relative(0.01);
  float gate_sigmas = 3.0f;
  // Association gate |z_model - z| along the ray (floor, metres). z_model is where the ray meets
  // the surfel's disc (the index map), so slanted surfaces (the road) do not need a wider gate.
  float association_dist_m = 0.05f;
  float association_angle_rad = 0.5f;
  // Gaussian radial confidence weight exp(-gamma^2 / (2 sigma^2)), gamma = pixel distance from
  // the principal point / normaliser; normaliser <= 0 means half the image diagonal (EF: 400 px
  // at 640x480).
  float confidence_sigma = 0.6f;
  float radial_normaliser_px = 0.0f;
  // New surfels only on every stride-th pixel in x and y, the phase alternating per frame (EF: 2).
  int new_surfel_stride = 2;
  int unstable_timeout = 20;
  // Free space: a measurement this far behind an unstable surfel (more than the gate, and more
  // than this floor) removes that surfel.
  float free_space_margin_m = 0.05f;
  // Redundant surfels: two that win neighbouring pixels of the index map, lie closer than this
  // fraction of the smaller radius and have normals within redundant_angle_rad are merged into
  // one (confidence-weighted, as a measurement would be). 0 = off.
  float redundant_dist_factor = 0.5f;
  float redundant_angle_rad = 0.2f;
  void Check() const;
};

struct FusionStats {
  size_t merged = 0;
  size_t added = 0;
  size_t removed_timeout = 0;
  size_t removed_free_space = 0;
  size_t merged_redundant = 0;  // surfels merged into a redundant twin (and removed)
};

// Surfel radius (EF): sqrt(2) d / f / |n_z|, capped at twice the fronto-parallel value.
float SurfelRadius(float depth, float normal_z, float focal);
// Gaussian radial confidence of a measurement at pixel (u, v).
float MeasurementConfidence(float u, float v, const geometry::PinholeCamera& camera,
                            const FusionOptions& options);

// Fuses `frame` taken at T_world_cam (frame number `now`) into `map`. `index_map` must be the
// prediction of all active surfels (any confidence) from that same pose, made before this call.
FusionStats Fuse(SurfelMap& map, const InputFrame& frame, const ModelPrediction& index_map,
                 const geometry::PinholeCamera& camera, const geometry::SE3& T_world_cam, int now,
                 const FusionOptions& options);

}  // namespace hsdslam::dense
