// Any single-input ONNX depth network run through OpenCV dnn: pre-processing (resize or crop,
// channel order, mean/std), inference, and mapping the output back to a depth map at the size of
// the input image.
#pragma once

#include <array>
#include <filesystem>
#include <map>
#include <opencv2/core.hpp>
#include <opencv2/dnn.hpp>
#include <string>

namespace hsdslam::depth {

enum class ResizePolicy {
  kStretch,     // resize the whole image to the input size (aspect ratio not kept)
  kCenterCrop,  // scale to cover the input size keeping the aspect ratio, crop the centre
  kBottomCrop,  // as kCenterCrop, but keep the bottom rows (the road) and drop the sky
};
enum class OutputKind {
  kDepth,         // larger = farther, used as is
  kInverseDepth,  // depth = 1 / output
  kDisparity,     // pixels at network resolution: depth = fx_net * baseline / output
};
enum class ChannelOrder { kRGB, kBGR };

ResizePolicy ParseResizePolicy(const std::string& name);
OutputKind ParseOutputKind(const std::string& name);
ChannelOrder ParseChannelOrder(const std::string& name);

struct OnnxDepthOptions {
  std::filesystem::path model;
  int input_height = 192;
  int input_width = 640;
  // The network needs H and W divisible by this (fastdepth: 32, pydnet++: 64); 1 = anything.
  int size_multiple = 1;
  ResizePolicy resize = ResizePolicy::kStretch;
  ChannelOrder channels = ChannelOrder::kRGB;
  double pixel_scale = 1.0 / 255.0;  // applied before mean/std
  std::array<double, 3> mean = {0.0, 0.0, 0.0};
  std::array<double, 3> stddev = {1.0, 1.0, 1.0};
  OutputKind output = OutputKind::kDepth;
  double baseline = 0.0;  // metres, kDisparity only
  int output_index = 0;   // which unconnected output of the graph
  // Output depths outside [min_depth, max_depth] become 0 (invalid); max_depth 0 = no cap.
  double min_depth = 1e-3;
  double max_depth = 0.0;
  // cv::dnn backend and target names: "opencv"/"default", "cpu"/"opencl"/"opencl-fp16".
  std::string backend = "opencv";
  std::string target = "cpu";
  // The output is metric depth (from the model's metadata): no scale recovery needed.
  bool metric = false;

  // Throws std::invalid_argument naming the bad option.
  void Check() const;
};

// The model's metadata_props (empty when it has none, or in builds without libonnx). Throws
// io::IoError naming the file when it is not a readable ONNX model.
std::map<std::string, std::string> ReadOnnxMetadata(const std::filesystem::path& model);
// True when this build can read metadata_props (libonnx was found).
bool CanReadOnnxMetadata();

// Sets the options that the hsdslam.* metadata keys name (input_height, input_width,
// size_multiple, resize, channels, pixel_scale, mean, std, output, metric, min_depth, max_depth:
// what train-depth's export writes). Throws std::invalid_argument naming `model` and the key.
void ApplyOnnxMetadata(const std::map<std::string, std::string>& metadata,
                       const std::filesystem::path& model, OnnxDepthOptions& options);

// Defaults for `model`: its hsdslam.* metadata where present, else per-model defaults for the
// two models in ../shared/models (by file name), else generic ones.
OnnxDepthOptions DefaultOnnxOptions(const std::filesystem::path& model);

struct NetworkOutput {
  cv::Mat raw;        // CV_32FC1 network output at network resolution, before the kind conversion
  cv::Mat depth;      // CV_32FC1 at the image size, 0 = invalid (cropped away or out of range)
  bool valid = true;  // false when the output held NaN/Inf (depth then all 0)
};

class OnnxDepthNetwork {
 public:
  // Loads the model and runs it once on a blank input so that a model that cannot take the
  // configured input (wrong rank, fixed or unsatisfiable axes) or gives a non-map output fails
  // here, before any sequence is processed. Throws io::IoError for a missing/corrupt file and
  // std::invalid_argument for an unusable model/option combination.
  explicit OnnxDepthNetwork(OnnxDepthOptions options);

  // `image` is CV_8UC3 BGR (as cv::imread gives) or CV_8UC1. `fx` is needed for kDisparity.
  NetworkOutput Infer(const cv::Mat& image, double fx = 0.0);

  // The blob fed to the network for `image` (1x3xHxW float).
  cv::Mat Preprocess(const cv::Mat& image) const;
  // Raw forward pass on a prepared blob; returns the output as HxW CV_32FC1.
  cv::Mat Forward(const cv::Mat& blob);
  // Raw output -> depth at `image_size` (kind conversion, crop placement, range limits); a raw
  // map holding NaN/Inf gives valid = false and an all-zero depth.
  NetworkOutput Postprocess(const cv::Mat& raw, const cv::Size& image_size, double fx) const;

  const OnnxDepthOptions& options() const { return options_; }

 private:
  // Region of the image that the network sees, in image pixels.
  cv::Rect2d InputRegion(const cv::Size& image) const;

  OnnxDepthOptions options_;
  cv::dnn::Net net_;
  std::string output_name_;
};

}  // namespace hsdslam::depth
