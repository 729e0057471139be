// The common view of every dataset: frame i has a timestamp, a grey and (where present) colour
// image, optionally a right image, a metric depth map, a LiDAR scan and a ground-truth pose.
#pragma once

#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::io {

// kDepth: the dataset's own depth measurement delivered in Frame::depth (an RGB-D sensor, or the
// exact rendered depth of a synthetic sequence). kGroundTruthDepth: reference depth for evaluation
// (KITTI depth benchmark PNGs, rendered depth), from LoadGroundTruthDepth().
enum class Channel { kColor, kRight, kDepth, kLidar, kGroundTruth, kGroundTruthDepth };
std::string ChannelName(Channel c);

struct Frame {
  size_t index = 0;
  double timestamp = 0.0;  // seconds
  std::string name;        // file stem of the frame's image, e.g. "000042"
  cv::Mat gray;            // CV_8UC1, always present
  cv::Mat color;           // CV_8UC3 BGR; empty when the dataset has only grey images
  cv::Mat right;           // rectified right image (grey or colour); empty when absent
  cv::Mat depth;           // CV_32FC1 metres aligned with `color`/`gray`, 0 = invalid; may be empty
  std::optional<geometry::SE3> T_world_cam;  // ground truth of the (left) camera
};

// A LiDAR scan in the sensor frame: x, y, z, reflectance per row (CV_32FC4 or N x 4 floats).
struct LidarScan {
  std::vector<Eigen::Vector4f> points;
};

// What LoadFrame decodes besides the grey (and colour) image. A run whose depth comes from
// elsewhere (a network, files) needs neither the right image nor the dataset's depth, and decoding
// them was most of a KITTI-layout frame's load time.
struct FrameRequest {
  bool right = true;  // the rectified right image
  bool depth = true;  // the dataset's own depth map (Frame::depth)
  FrameRequest operator|(const FrameRequest& o) const {
    return {right || o.right, depth || o.depth};
  }
};

class Sequence {
 public:
  virtual ~Sequence() = default;

  virtual std::string Format() const = 0;  // "kitti-odometry", "kitti-raw", "tum-rgbd", "7scenes"
  virtual std::filesystem::path Root() const = 0;
  virtual size_t NumFrames() const = 0;
  // Loads frame i (images decoded). Throws IoError naming the file for unreadable data.
  virtual Frame LoadFrame(size_t i) const = 0;
  // The same, leaving out what `request` does not ask for (readers that can skip decoding it do;
  // the default loads everything and drops it).
  virtual Frame LoadFrame(size_t i, const FrameRequest& request) const;
  virtual double Timestamp(size_t i) const = 0;
  virtual std::string FrameName(size_t i) const = 0;
  // Intrinsics of the left (colour where present, else grey) camera.
  virtual geometry::PinholeCamera Camera() const = 0;
  // Stereo baseline in metres; 0 when there is no right camera.
  virtual double Baseline() const { return 0.0; }
  virtual double RateHz() const = 0;
  virtual std::vector<Channel> Channels() const = 0;
  bool Has(Channel c) const;
  // Ground truth T_world_cam for frame i, when the dataset has it.
  virtual std::optional<geometry::SE3> GroundTruth(size_t i) const = 0;
  // LiDAR scan for frame i and its extrinsics (T_cam_lidar, to the left camera of Camera()).
  virtual std::optional<LidarScan> LoadLidar(size_t /*i*/) const { return std::nullopt; }
  virtual std::optional<geometry::SE3> T_cam_lidar() const { return std::nullopt; }
  // Reference depth (CV_32FC1 metres, 0 = none) for frame i, aligned with Camera(), if any.
  virtual std::optional<cv::Mat> LoadGroundTruthDepth(size_t /*i*/) const { return std::nullopt; }
  // Camera height above the ground in metres when the rig defines it (KITTI: 1.65).
  virtual std::optional<double> CameraHeight() const { return std::nullopt; }
  // Human-readable remarks made while opening (e.g. "no times.txt: 10 Hz assumed").
  const std::vector<std::string>& Notes() const { return notes_; }

 protected:
  std::vector<std::string> notes_;
};

// Detects the format of `path` and opens it. A KITTI odometry root holding exactly one sequence
// is opened as that sequence. Throws IoError when nothing is recognised.
std::unique_ptr<Sequence> OpenSequence(const std::filesystem::path& path);

// Sum of distances between consecutive ground-truth positions (0 without ground truth).
double GroundTruthPathLength(const Sequence& seq);

}  // namespace hsdslam::io
