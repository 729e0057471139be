// A frame of the sparse tracker: ORB keypoints (distorted and undistorted), descriptors, the depth
// of each keypoint and its virtual right coordinate, a grid for area queries and a lazy BoW.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "sparse/orb_extractor.h"
#include "sparse/vocabulary.h"

namespace hsdslam::sparse {

class MapPoint;
class KeyFrame;

// Grid used to bucket keypoints for area queries (ORB-SLAM's
// FRAME_GRID_COLS/ROWS).
inline constexpr int kGridCols = 64;
inline constexpr int kGridRows = 48;

// Everything about the camera and the pyramid that frames and keyframes share (immutable).
struct Calibration {
  geometry::PinholeCamera camera;  // with its distortion; keypoints are undistorted with it
  double fx = 0, fy = 0, cx = 0, cy = 0;
  double baseline = 0;  // metres (virtual for RGB-D)
  // depth_weight * baseline * fx: the virtual right camera of the depth residual (see
  // SparseSlamOptions::depth_weight).
  double bf = 0;
  double th_depth = 0;  // close/far split in metres (ThDepth * baseline)
  // Keypoint depth is dropped where the 3x3 inverse depth around it is not locally planar by more
  // than this fraction (0: keep all); see DepthEdgeThreshold in SparseSlamOptions.
  double depth_edge_threshold = 0;
  // Bounds of the undistorted image.
  double min_x = 0, max_x = 0, min_y = 0, max_y = 0;
  double grid_inv_width = 0, grid_inv_height = 0;
  int num_levels = 0;
  double scale_factor = 1.2;
  double log_scale_factor = 0;
  std::vector<double> scale_factors, level_sigma2, inv_level_sigma2;

  // th_depth_factor is ORB-SLAM's ThDepth (a multiple of the baseline).
  static std::shared_ptr<const Calibration> Create(const geometry::PinholeCamera& camera,
                                                   double baseline, double th_depth_factor,
                                                   const OrbExtractor& extractor,
                                                   double depth_edge_threshold = 0.0,
                                                   double depth_weight = 1.0);
  bool InImage(double u, double v) const {
    return u >= min_x && u < max_x && v >= min_y && v < max_y;
  }
  // Pinhole projection of a camera-frame point to undistorted pixels (z must be > 0).
  Eigen::Vector2d Project(const Eigen::Vector3d& p_cam) const {
    return {fx * p_cam.x() / p_cam.z() + cx, fy * p_cam.y() / p_cam.z() + cy};
  }
};

// The immutable result of feature extraction on one image, shared by a Frame and the KeyFrame made
// from it (so promoting a frame copies nothing).
struct Features {
  std::shared_ptr<const Calibration> calib;
  std::vector<cv::KeyPoint> keys;      // as detected (distorted image)
  std::vector<cv::KeyPoint> keys_un;   // undistorted
  std::vector<float> depth;            // metres, -1 = none
  std::vector<float> u_right;          // u_undist - bf / depth, -1 = monocular observation
  cv::Mat descriptors;                 // N x 32 CV_8UC1
  std::vector<std::vector<int>> grid;  // kGridCols * kGridRows cells of keypoint indices
  BowVector bow;
  FeatureVector feature_vector;
  bool has_bow = false;

  size_t N() const { return keys.size(); }
  const uint8_t* Descriptor(size_t i) const {
    return descriptors.ptr<uint8_t>(static_cast<int>(i));
  }
  // Indices of the undistorted keypoints within a square of half-size r around (x, y), with an
  // octave in [min_level, max_level] (negative = unbounded).
  std::vector<int> FeaturesInArea(double x, double y, double r, int min_level = -1,
                                  int max_level = -1) const;
  // Camera-frame point of keypoint i from its depth; nullopt without depth.
  std::optional<Eigen::Vector3d> UnprojectCam(size_t i) const;
  void ComputeBow(const Vocabulary& vocabulary, int levels_up);
  // (Re)builds `grid` from keys_un.
  void AssignToGrid();
};

// Builds the features of one image. `depth` may be empty (monocular observations only); a depth map
// of the wrong size or type is ignored and described in *warning.
std::shared_ptr<Features> ExtractFeatures(const cv::Mat& gray, const cv::Mat& depth,
                                          const OrbExtractor& extractor,
                                          std::shared_ptr<const Calibration> calib,
                                          std::string* warning);

// A frame being tracked.
class Frame {
 public:
  Frame() = default;
  Frame(std::shared_ptr<Features> features, size_t index, double timestamp);

  size_t N() const { return features_ ? features_->N() : 0; }
  const Features& features() const { return *features_; }
  Features& mutable_features() { return *features_; }
  std::shared_ptr<Features> shared_features() const { return features_; }
  const Calibration& calib() const { return *features_->calib; }

  size_t index = 0;
  double timestamp = 0.0;
  std::optional<geometry::SE3> T_cam_world;
  std::vector<std::shared_ptr<MapPoint>> map_points;  // per keypoint, null = unmatched
  std::vector<bool> outlier;                          // per keypoint
  std::shared_ptr<KeyFrame> reference_kf;

  int NumMatched() const;

 private:
  std::shared_ptr<Features> features_;
};

}  // namespace hsdslam::sparse
