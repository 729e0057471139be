// The dense-only SLAM loop (ElasticFusion mode without loop closure): predict, track frame to
// model, fuse only frames whose tracking succeeded. Knows nothing of the sparse tracker: it takes
// RGB-D frames and an optional initial pose and returns the refined pose.
#pragma once

#include <optional>
#include <string>

#include <opencv2/core.hpp>

#include "dense/frame_to_model_tracker.h"
#include "dense/fusion.h"
#include "dense/prediction.h"
#include "dense/surfel_map.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::dense {

struct DenseSlamOptions {
  SurfelMapOptions map;
  PreprocessOptions preprocess;
  FusionOptions fusion;
  TrackerOptions tracker;
  // Depth range of the model prediction (EF's maxDepthProcessed is 20 m indoors).
  float prediction_max_depth = 80.0f;
  // Track against stable surfels only (EF) while they cover at least this fraction of the image;
  // below it (the start, newly seen areas) all active surfels are used (0 = always all).
  float stable_tracking_coverage = 0.5f;
  void Check() const;
};

struct DenseFrameResult {
  int frame = 0;  // running frame number (the surfels' time)
  geometry::SE3 T_world_cam;
  bool tracked = false;  // tracking succeeded (always true for the first frame)
  bool fused = false;
  std::string failure;
  TrackingResult tracking;
  FusionStats fusion;
  double ms_preprocess = 0, ms_tracking = 0, ms_fusion = 0, ms_prediction = 0;
  size_t surfels = 0;
  size_t surfels_in_view = 0;  // visited by the tracking prediction
};

class DenseSlam {
 public:
  DenseSlam(const geometry::PinholeCamera& camera, DenseSlamOptions options = {});

  // `image` CV_8UC3 BGR or CV_8UC1; `depth` CV_32F metres (0 invalid). Without an initial pose
  // tracking starts from the previous pose. The first frame is placed at the initial pose
  // (identity by default) and defines the map.
  DenseFrameResult Process(const cv::Mat& image, const cv::Mat& depth,
                           const std::optional<geometry::SE3>& T_world_init = std::nullopt);

  const SurfelMap& map() const { return map_; }
  const geometry::PinholeCamera& camera() const { return camera_; }
  const DenseSlamOptions& options() const { return options_; }
  int frames() const { return frame_; }

 private:
  ModelPrediction PredictForTracking(const geometry::SE3& T_world_cam) const;

  geometry::PinholeCamera camera_;
  DenseSlamOptions options_;
  FrameToModelTracker tracker_;
  SurfelMap map_;
  int frame_ = 0;
  int fused_frames_ = 0;
  geometry::SE3 T_world_last_;  // pose of the last successfully tracked frame
  ModelPrediction last_prediction_;  // rendered at T_world_last_ after its fusion
};

}  // namespace hsdslam::dense
