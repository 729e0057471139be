// A sequence from a camera with lens distortion (TUM freiburg1/2), seen through the ideal pinhole
// camera with the same intrinsics: colour, grey, depth and reference depth are undistorted once
// per frame (one remap table built up front; depth by nearest neighbour so that no depth is
// invented between surfaces). The dense module needs undistorted images; the commands wrap a
// distorted sequence in this for it.
#pragma once

#include <memory>
#include <opencv2/core.hpp>

#include "io/sequence.h"

namespace hsdslam::io {

class UndistortedSequence : public Sequence {
 public:
  explicit UndistortedSequence(std::unique_ptr<Sequence> inner);

  std::string Format() const override { return inner_->Format(); }
  std::filesystem::path Root() const override { return inner_->Root(); }
  size_t NumFrames() const override { return inner_->NumFrames(); }
  Frame LoadFrame(size_t i) const override;
  double Timestamp(size_t i) const override { return inner_->Timestamp(i); }
  std::string FrameName(size_t i) const override { return inner_->FrameName(i); }
  geometry::PinholeCamera Camera() const override { return camera_; }
  double Baseline() const override { return inner_->Baseline(); }
  double RateHz() const override { return inner_->RateHz(); }
  std::vector<Channel> Channels() const override { return inner_->Channels(); }
  std::optional<geometry::SE3> GroundTruth(size_t i) const override {
    return inner_->GroundTruth(i);
  }
  std::optional<LidarScan> LoadLidar(size_t i) const override { return inner_->LoadLidar(i); }
  std::optional<geometry::SE3> T_cam_lidar() const override { return inner_->T_cam_lidar(); }
  std::optional<cv::Mat> LoadGroundTruthDepth(size_t i) const override;
  std::optional<double> CameraHeight() const override { return inner_->CameraHeight(); }

  // Image `m` (of the distorted camera's size) undistorted; nearest neighbour for depth.
  cv::Mat Undistort(const cv::Mat& m, bool nearest) const;

 private:
  std::unique_ptr<Sequence> inner_;
  geometry::PinholeCamera camera_;  // the inner camera without distortion
  cv::Mat map_x_, map_y_;
};

// `seq` wrapped in UndistortedSequence when its camera has distortion, else `seq` itself.
std::unique_ptr<Sequence> UndistortIfNeeded(std::unique_ptr<Sequence> seq);

}  // namespace hsdslam::io
