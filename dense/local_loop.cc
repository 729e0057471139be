#include "dense/local_loop.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

namespace hsdslam::dense {

void LocalLoopOptions::Check() const {
  if (every_n_frames < 1) throw std::invalid_argument("local loop: every_n_frames must be >= 1");
  if (!(min_inactive_coverage >= 0.0f && min_inactive_coverage <= 1.0f)) {
    throw std::invalid_argument("local loop: min_inactive_coverage must be in [0, 1]");
  }
  if (!(min_inlier_fraction >= 0.0f && min_inlier_fraction <= 1.0f)) {
    throw std::invalid_argument("local loop: min_inlier_fraction must be in [0, 1]");
  }
  if (!(max_icp_rms_sigma > 0.0f) || !(max_cov_diag > 0.0)) {
    throw std::invalid_argument("local loop: the residual and covariance gates must be > 0");
  }
  if (!(max_translation_m > 0.0f) || !(max_rotation_deg > 0.0f)) {
    throw std::invalid_argument("local loop: the jump gates must be > 0");
  }
  if (grid_step_px < 1) throw std::invalid_argument("local loop: grid_step_px must be >= 1");
  if (!(w_rgb >= 0.0f)) throw std::invalid_argument("local loop: w_rgb must be >= 0");
  if (!(min_correction_m >= 0.0)) {
    throw std::invalid_argument("local loop: min_correction_m must be >= 0");
  }
  graph.Check();
}

DeformationGraphOptions LocalLoopOptions::LocalLoopGraphOptions() {
  DeformationGraphOptions o;
  o.node_every_n_surfels = 1000;
  o.min_mean_error_before = 0.0;  // min_correction_m decides
  o.max_mean_error_after = 0.02;
  o.max_relative_error_after = 0.3;
  o.max_total_cost_after = std::numeric_limits<double>::max();
  return o;
}

std::string LocalLoopOutcomeName(LocalLoopOutcome o) {
  switch (o) {
    case LocalLoopOutcome::kNotTried:
      return "not-tried";
    case LocalLoopOutcome::kNoInactiveModel:
      return "no-inactive-model";
    case LocalLoopOutcome::kRegistrationFailed:
      return "registration-failed";
    case LocalLoopOutcome::kAligned:
      return "aligned";
    case LocalLoopOutcome::kDeformed:
      return "deformed";
    case LocalLoopOutcome::kRejected:
      return "rejected";
  }
  return "unknown";
}

InputFrame PredictionAsInput(const ModelPrediction& prediction,
                             const geometry::PinholeCamera& camera,
                             const PreprocessOptions& options) {
  cv::Mat depth(prediction.height, prediction.width, CV_32F, cv::Scalar(0.0f));
  for (int v = 0; v < prediction.height; ++v) {
    const auto* vertex = prediction.vertex.ptr<cv::Vec3f>(v);
    auto* z = depth.ptr<float>(v);
    for (int u = 0; u < prediction.width; ++u) {
      if (std::isfinite(vertex[u][2]) && vertex[u][2] > 0.0f) z[u] = vertex[u][2];
    }
  }
  return Preprocess(prediction.color, depth, camera, options);
}

std::vector<DeformationConstraint> LocalLoopConstraints(const ModelPrediction& active,
                                                        const ModelPrediction& inactive,
                                                        const geometry::SE3& T_world_cam,
                                                        const geometry::SE3& T_world_registered,
                                                        int now, int grid_step_px,
                                                        double* mean_correction_m) {
  std::vector<DeformationConstraint> points, pins;
  double sum = 0.0;
  const int step = grid_step_px;
  for (int v = step / 2; v < active.height; v += step) {
    for (int u = step / 2; u < active.width; u += step) {
      const cv::Vec3f a = active.vertex.at<cv::Vec3f>(v, u);
      const cv::Vec3f b = inactive.vertex.at<cv::Vec3f>(v, u);
      if (!std::isfinite(a[2]) || !std::isfinite(b[2]) || inactive.IndexAt(u, v) == kNoSurfel) {
        continue;
      }
      const Eigen::Vector3d p(a[0], a[1], a[2]);
      const Eigen::Vector3d source = T_world_cam * p, target = T_world_registered * p;
      points.push_back(DeformationConstraint::Point(source, now, target));
      pins.push_back(DeformationConstraint::Pin(T_world_cam * Eigen::Vector3d(b[0], b[1], b[2]),
                                                inactive.t0.at<int32_t>(v, u)));
      sum += (target - source).norm();
    }
  }
  *mean_correction_m = points.empty() ? 0.0 : sum / static_cast<double>(points.size());
  points.insert(points.end(), pins.begin(), pins.end());
  return points;
}

TrackerOptions LocalLoopTrackerOptions(const TrackerOptions& tracking,
                                       const LocalLoopOptions& loop) {
  TrackerOptions o = tracking;
  o.require_lower_cost = false;  // the initial pose is the map's, not a measurement
  o.min_inlier_fraction = loop.min_inlier_fraction;
  o.max_icp_rms_sigma = loop.max_icp_rms_sigma;
  o.max_cov_diag = loop.max_cov_diag;
  o.max_translation_jump_m = loop.max_translation_m;
  o.max_rotation_jump_deg = loop.max_rotation_deg;
  o.w_rgb = loop.w_rgb;
  return o;
}

size_t ReactivateSeen(const ModelPrediction& prediction, int now, SurfelMap* map) {
  std::vector<SurfelHandle> seen = prediction.index;
  std::sort(seen.begin(), seen.end());
  seen.erase(std::unique(seen.begin(), seen.end()), seen.end());
  size_t n = 0;
  for (SurfelHandle h : seen) {
    if (h == kNoSurfel) continue;
    map->Mutable(h).t = now;
    map->NoteUpdated(h);
    ++n;
  }
  return n;
}

}  // namespace hsdslam::dense
