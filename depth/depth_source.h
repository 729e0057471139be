// One interface for every way of getting a metric depth map per frame: a network (plus scale
// recovery), stereo matching, the dataset's own depth sensor, projected LiDAR, ground truth, the
// predicted_depth/ folder of a rendered sequence, or a folder of maps written by another tool.
#pragma once

#include <filesystem>
#include <memory>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <vector>

#include "depth/onnx_depth_network.h"
#include "depth/scale_recovery.h"
#include "depth/stereo_depth.h"
#include "io/depth_noise.h"
#include "io/sequence.h"

namespace hsdslam::depth {

struct DepthMap {
  cv::Mat depth;       // CV_32FC1 metres at the camera size, 0 = invalid
  cv::Mat confidence;  // CV_32FC1 in [0, 1] where the source knows it; empty otherwise
  bool valid = true;   // false: the source has nothing for this frame (depth is then all 0)
  std::optional<FrameScale> scale;    // set by scale recovery
  std::vector<std::string> warnings;  // what went wrong with this frame's depth (frames.csv)
};

class DepthSource {
 public:
  virtual ~DepthSource() = default;
  virtual std::string Name() const = 0;
  // Throws std::invalid_argument (or io::IoError) when `seq` lacks what this source needs, so that
  // a run fails before its first frame.
  virtual void CheckSequence(const io::Sequence& seq) const = 0;
  // Depth for an already loaded frame of `seq`.
  virtual DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& frame) = 0;
  // What ComputeFrame reads of the frame besides its images: load frames with it, so that
  // nothing else is decoded.
  virtual io::FrameRequest Needs() const { return {false, false}; }
  // The per-pixel noise of this source's depth on `seq` (io/depth_noise.h): sensor: structured
  // light; stereo: z^2 sigma_d / (f b); network, predicted, file: relative; LiDAR, gt: constant.
  virtual io::DepthNoiseModel Noise(const io::Sequence& seq) const = 0;

  DepthMap Compute(const io::Sequence& seq, size_t i) {
    return ComputeFrame(seq, seq.LoadFrame(i));
  }
};

// The source names the factory knows.
const std::vector<std::string>& DepthSourceNames();

struct DepthSourceOptions {
  std::string source = "network";   // network|stereo|sensor|lidar|gt|predicted|file
  OnnxDepthOptions network;         // source "network"
  StereoOptions stereo;             // source "stereo" (and as a scale reference)
  std::filesystem::path depth_dir;  // source "file"; "predicted": overrides the folder
  double png_scale = 256.0;         // 16-bit PNG value per metre for "file"/"predicted"
  // Noise of "network", "predicted" and "file" depth: sigma = relative_sigma * z. The default is
  // measured on the loop render's predicted depth (see docs/BENCHMARKS.md, "depth noise").
  double relative_sigma = 0.05;
  // Disparity error of "stereo" (SGBM with sub-pixel refinement: 0.1-0.5 px).
  double stereo_disparity_sigma_px = 0.25;
  // Scale recovery applied on top of the source (meant for "network").
  ScaleRecoveryOptions scale;
  // Metric reference for --scale sparse: "lidar" or "stereo" (empty: lidar when the sequence has
  // scans, else stereo). --scale lidar always uses the LiDAR scan.
  std::string scale_reference;

  void Check() const;
};

// Builds the source; a network model is loaded (and trial-run) here. Throws on bad options.
std::unique_ptr<DepthSource> MakeDepthSource(const DepthSourceOptions& options);

// Reads one depth map written by another tool: 16-bit PNG (value / png_scale metres), 32-bit
// float PFM/EXR/TIFF through cv::imread, or NPY float32/float64. Throws io::IoError naming it.
cv::Mat ReadDepthFile(const std::filesystem::path& file, double png_scale = 256.0);

// The file for frame `name` in `dir`: the first of name.{png,npy,pfm,exr,tiff,tif} that exists.
std::optional<std::filesystem::path> FindDepthFile(const std::filesystem::path& dir,
                                                   const std::string& name);

}  // namespace hsdslam::depth
