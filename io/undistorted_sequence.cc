#include "io/undistorted_sequence.h"

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace hsdslam::io {

UndistortedSequence::UndistortedSequence(std::unique_ptr<Sequence> inner)
    : inner_(std::move(inner)) {
  const geometry::PinholeCamera c = inner_->Camera();
  camera_ = geometry::PinholeCamera(c.width(), c.height(), c.fx(), c.fy(), c.cx(), c.cy());
  const geometry::Distortion& d = c.distortion();
  const cv::Matx33d K(c.fx(), 0, c.cx(), 0, c.fy(), c.cy(), 0, 0, 1);
  const cv::Matx<double, 1, 5> dist(d.k1, d.k2, d.p1, d.p2, d.k3);
  // For each pixel of the ideal camera, where it lies in the distorted image.
  cv::initUndistortRectifyMap(K, dist, cv::noArray(), K, cv::Size(c.width(), c.height()), CV_32FC1,
                              map_x_, map_y_);
  notes_ = inner_->Notes();
  notes_.push_back("lens distortion removed: images and depth undistorted to the pinhole camera");
}

cv::Mat UndistortedSequence::Undistort(const cv::Mat& m, bool nearest) const {
  if (m.empty() || m.size() != map_x_.size()) return m;
  cv::Mat out;
  cv::remap(m, out, map_x_, map_y_, nearest ? cv::INTER_NEAREST : cv::INTER_LINEAR,
            cv::BORDER_CONSTANT, cv::Scalar::all(0));
  return out;
}

Frame UndistortedSequence::LoadFrame(size_t i) const {
  Frame f = inner_->LoadFrame(i);
  f.gray = Undistort(f.gray, false);
  f.color = Undistort(f.color, false);
  f.depth = Undistort(f.depth, true);
  return f;
}

std::optional<cv::Mat> UndistortedSequence::LoadGroundTruthDepth(size_t i) const {
  std::optional<cv::Mat> d = inner_->LoadGroundTruthDepth(i);
  if (d) *d = Undistort(*d, true);
  return d;
}

std::unique_ptr<Sequence> UndistortIfNeeded(std::unique_ptr<Sequence> seq) {
  if (seq->Camera().distortion().IsZero()) return seq;
  return std::make_unique<UndistortedSequence>(std::move(seq));
}

}  // namespace hsdslam::io
