#include "dense/dense_slam.h"

#include <chrono>
#include <stdexcept>

namespace hsdslam::dense {
namespace {

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

void DenseSlamOptions::Check() const {
  map.Check();
  preprocess.Check();
  fusion.Check();
  tracker.Check();
  if (!(prediction_max_depth > preprocess.min_depth)) {
    throw std::invalid_argument("DenseSlamOptions: prediction_max_depth must exceed min_depth");
  }
  if (!(stable_tracking_coverage >= 0.0f && stable_tracking_coverage <= 1.0f)) {
    throw std::invalid_argument("DenseSlamOptions: stable_tracking_coverage must be in [0, 1]");
  }
}

DenseSlam::DenseSlam(const geometry::PinholeCamera& camera, DenseSlamOptions options)
    : camera_(camera), options_(options), tracker_(options.tracker), map_(options.map) {
  options_.Check();
  if (auto why = camera_.Validate()) {
    throw std::invalid_argument("DenseSlam: invalid camera: " + *why);
  }
  if (!camera_.distortion().IsZero()) {
    throw std::invalid_argument(
        "DenseSlam: the camera has lens distortion; the dense module needs undistorted images");
  }
}

ModelPrediction DenseSlam::PredictForTracking(const geometry::SE3& T_world_cam) const {
  PredictionOptions po;
  po.mode = TimeFilter::kActive;
  po.max_depth = options_.prediction_max_depth;
  if (options_.stable_tracking_coverage > 0.0f) {
    po.min_confidence = options_.map.c_stable;
    ModelPrediction stable = Predict(map_, camera_, T_world_cam, frame_, po);
    const double pixels = static_cast<double>(camera_.width()) * camera_.height();
    if (static_cast<double>(stable.ValidPixels()) >= options_.stable_tracking_coverage * pixels) {
      return stable;
    }
    po.min_confidence = 0.0f;
  }
  return Predict(map_, camera_, T_world_cam, frame_, po);
}

DenseFrameResult DenseSlam::Process(const cv::Mat& image, const cv::Mat& depth,
                                    const std::optional<geometry::SE3>& T_world_init) {
  DenseFrameResult res;
  res.frame = frame_;
  auto t0 = std::chrono::steady_clock::now();
  const InputFrame input = Preprocess(image, depth, camera_, options_.preprocess);
  res.ms_preprocess = MsSince(t0);

  const geometry::SE3 guess = T_world_init.value_or(T_world_last_);
  if (map_.size() == 0) {
    // Nothing to track against: the frame defines the map (if it has any depth).
    res.T_world_cam = guess;
    res.tracked = input.valid_pixels > 0;
    if (!res.tracked) res.failure = "no valid depth to start the map";
  } else {
    t0 = std::chrono::steady_clock::now();
    res.tracking = tracker_.Track(input, last_prediction_, T_world_last_, guess, camera_);
    res.ms_tracking = MsSince(t0);
    res.tracked = res.tracking.ok;
    res.failure = res.tracking.failure;
    res.T_world_cam = res.tracking.T_world_cam;
  }

  if (res.tracked) {
    // Fusion needs the index map of all active surfels at the tracked pose.
    t0 = std::chrono::steady_clock::now();
    PredictionOptions po;
    po.mode = TimeFilter::kActive;
    po.max_depth = options_.prediction_max_depth;
    const ModelPrediction index_map = Predict(map_, camera_, res.T_world_cam, frame_, po);
    res.ms_prediction += MsSince(t0);
    t0 = std::chrono::steady_clock::now();
    res.fusion = Fuse(map_, input, index_map, camera_, res.T_world_cam, frame_, options_.fusion);
    res.ms_fusion = MsSince(t0);
    res.fused = true;
    ++fused_frames_;
    T_world_last_ = res.T_world_cam;
    t0 = std::chrono::steady_clock::now();
    last_prediction_ = PredictForTracking(T_world_last_);
    res.ms_prediction += MsSince(t0);
    res.surfels_in_view = last_prediction_.surfels_visited;
  }
  res.surfels = map_.size();
  ++frame_;
  return res;
}

}  // namespace hsdslam::dense
