// Synthetic scenes for the sparse tests: random 3D points seen by cameras, turned into Features
// with exact (or noisy) keypoints, depth and per-point random descriptors.
#pragma once

#include <Eigen/Core>
#include <memory>
#include <opencv2/core.hpp>
#include <random>
#include <vector>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "sparse/frame.h"
#include "sparse/orb_extractor.h"

namespace hsdslam::sparse::testing {

inline geometry::PinholeCamera TestCamera() {
  return geometry::PinholeCamera(640, 480, 500.0, 500.0, 320.0, 240.0);
}

inline std::shared_ptr<const Calibration> TestCalibration() {
  const OrbExtractor extractor{OrbExtractorOptions{}};
  return Calibration::Create(TestCamera(), 0.08, 40.0, extractor);
}

struct Scene {
  std::vector<Eigen::Vector3d> points;
  cv::Mat descriptors;  // one random row per point
};

// Points in a box in front of the origin camera (z in [2, 6] m).
inline Scene RandomScene(size_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> ux(-3, 3), uy(-2, 2), uz(2, 6);
  std::uniform_int_distribution<int> byte(0, 255);
  Scene s;
  s.descriptors = cv::Mat(static_cast<int>(n), 32, CV_8UC1);
  for (size_t i = 0; i < n; ++i) {
    s.points.emplace_back(ux(rng), uy(rng), uz(rng));
    for (int b = 0; b < 32; ++b) s.descriptors.at<uint8_t>(static_cast<int>(i), b) = byte(rng);
  }
  return s;
}

// Features of the scene seen from T_cam_world: one keypoint per visible point (octave 0, angle 0),
// pixel noise `sigma_px`, depth (exact) for all when with_depth. point_of[k] is the scene index of
// keypoint k.
inline std::shared_ptr<Features> ObserveScene(const Scene& s, const geometry::SE3& T_cam_world,
                                              std::shared_ptr<const Calibration> calib,
                                              double sigma_px, bool with_depth, uint32_t seed,
                                              std::vector<int>* point_of) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0.0, 1.0);
  auto f = std::make_shared<Features>();
  f->calib = calib;
  point_of->clear();
  std::vector<int> rows;
  for (size_t i = 0; i < s.points.size(); ++i) {
    const Eigen::Vector3d p = T_cam_world * s.points[i];
    if (p.z() <= 0.1) continue;
    const Eigen::Vector2d uv = calib->Project(p);
    if (!calib->InImage(uv.x(), uv.y())) continue;
    cv::KeyPoint kp(static_cast<float>(uv.x() + sigma_px * noise(rng)),
                    static_cast<float>(uv.y() + sigma_px * noise(rng)), 31.0f, 0.0f, 1.0f, 0);
    f->keys.push_back(kp);
    f->keys_un.push_back(kp);
    const float d = with_depth ? static_cast<float>(p.z()) : -1.0f;
    f->depth.push_back(d);
    f->u_right.push_back(with_depth ? static_cast<float>(kp.pt.x - calib->bf / d) : -1.0f);
    point_of->push_back(static_cast<int>(i));
    rows.push_back(static_cast<int>(i));
  }
  f->descriptors = cv::Mat(static_cast<int>(rows.size()), 32, CV_8UC1);
  for (size_t k = 0; k < rows.size(); ++k) {
    s.descriptors.row(rows[k]).copyTo(f->descriptors.row(static_cast<int>(k)));
  }
  // One BoW node for everything: BoW matching then reduces to descriptor matching.
  for (size_t k = 0; k < rows.size(); ++k) f->feature_vector[0].push_back(static_cast<int>(k));
  f->bow[0] = 1.0;
  f->has_bow = true;
  f->AssignToGrid();
  return f;
}

}  // namespace hsdslam::sparse::testing
