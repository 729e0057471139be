#include "depth/onnx_depth_network.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>
#include <utility>

#include "io/error.h"

#if HSDSLAM_DEPTH_ONNX_METADATA
#include <onnx/onnx_pb.h>
#endif

namespace hsdslam::depth {
namespace {

std::pair<int, int> ParseBackendTarget(const std::string& backend, const std::string& target) {
  int b = 0, t = 0;
  if (backend == "opencv") {
    b = cv::dnn::DNN_BACKEND_OPENCV;
  } else if (backend == "default") {
    b = cv::dnn::DNN_BACKEND_DEFAULT;
  } else {
    throw std::invalid_argument("dnn backend must be opencv or default, got '" + backend + "'");
  }
  if (target == "cpu") {
    t = cv::dnn::DNN_TARGET_CPU;
  } else if (target == "opencl") {
    t = cv::dnn::DNN_TARGET_OPENCL;
  } else if (target == "opencl-fp16") {
    t = cv::dnn::DNN_TARGET_OPENCL_FP16;
  } else {
    throw std::invalid_argument("dnn target must be cpu, opencl or opencl-fp16, got '" + target +
                                "'");
  }
  // DNN_BACKEND_DEFAULT resolves to the OpenCV backend in builds without Inference Engine.
  const int resolved = b == cv::dnn::DNN_BACKEND_DEFAULT ? cv::dnn::DNN_BACKEND_OPENCV : b;
  bool available = false;
  std::string list;
  for (const auto& [ab, at] : cv::dnn::getAvailableBackends()) {
    if (ab == resolved && at == t) available = true;
    list += " (" + std::to_string(ab) + "," + std::to_string(at) + ")";
  }
  if (!available) {
    throw std::invalid_argument("dnn backend/target " + backend + "/" + target +
                                " is not available in this OpenCV build; available (backend,"
                                "target) ids:" +
                                list);
  }
  return {b, t};
}

}  // namespace

ResizePolicy ParseResizePolicy(const std::string& name) {
  if (name == "stretch") return ResizePolicy::kStretch;
  if (name == "center-crop") return ResizePolicy::kCenterCrop;
  if (name == "bottom-crop") return ResizePolicy::kBottomCrop;
  throw std::invalid_argument("resize policy must be stretch, center-crop or bottom-crop, got '" +
                              name + "'");
}

OutputKind ParseOutputKind(const std::string& name) {
  if (name == "depth") return OutputKind::kDepth;
  if (name == "inverse-depth") return OutputKind::kInverseDepth;
  if (name == "disparity") return OutputKind::kDisparity;
  throw std::invalid_argument("output kind must be depth, inverse-depth or disparity, got '" +
                              name + "'");
}

ChannelOrder ParseChannelOrder(const std::string& name) {
  if (name == "rgb" || name == "RGB") return ChannelOrder::kRGB;
  if (name == "bgr" || name == "BGR") return ChannelOrder::kBGR;
  throw std::invalid_argument("channel order must be rgb or bgr, got '" + name + "'");
}

void OnnxDepthOptions::Check() const {
  if (model.empty()) throw std::invalid_argument("onnx: no model file given (--model)");
  if (input_height <= 0 || input_width <= 0) {
    throw std::invalid_argument("onnx: input size must be positive");
  }
  if (size_multiple < 1) throw std::invalid_argument("onnx: size_multiple must be >= 1");
  if (input_height % size_multiple != 0 || input_width % size_multiple != 0) {
    throw std::invalid_argument("onnx: input size " + std::to_string(input_height) + "x" +
                                std::to_string(input_width) + " must be a multiple of " +
                                std::to_string(size_multiple) + " for " +
                                model.filename().string());
  }
  if (!(pixel_scale > 0) || !std::isfinite(pixel_scale)) {
    throw std::invalid_argument("onnx: pixel_scale must be finite and > 0");
  }
  for (int c = 0; c < 3; ++c) {
    if (!(stddev[c] > 0) || !std::isfinite(stddev[c]) || !std::isfinite(mean[c])) {
      throw std::invalid_argument("onnx: mean must be finite and every std finite and > 0");
    }
  }
  if (output == OutputKind::kDisparity && !(baseline > 0)) {
    throw std::invalid_argument("onnx: disparity output needs a baseline > 0");
  }
  if (output_index < 0) throw std::invalid_argument("onnx: output_index must be >= 0");
  if (!(min_depth >= 0) || !(max_depth >= 0) || (max_depth > 0 && max_depth <= min_depth)) {
    throw std::invalid_argument("onnx: need 0 <= min_depth < max_depth (max_depth 0 = no cap)");
  }
  ParseBackendTarget(backend, target);
}

bool CanReadOnnxMetadata() { return HSDSLAM_DEPTH_ONNX_METADATA != 0; }

std::map<std::string, std::string> ReadOnnxMetadata(const std::filesystem::path& model) {
  std::map<std::string, std::string> out;
#if HSDSLAM_DEPTH_ONNX_METADATA
  std::ifstream in(model, std::ios::binary);
  if (!in) throw io::IoError(model, "cannot open the model file");
  onnx::ModelProto proto;
  if (!proto.ParseFromIstream(&in)) throw io::IoError(model, "not a readable ONNX model");
  for (const auto& p : proto.metadata_props()) out[p.key()] = p.value();
#else
  (void)model;
#endif
  return out;
}

void ApplyOnnxMetadata(const std::map<std::string, std::string>& metadata,
                       const std::filesystem::path& model, OnnxDepthOptions& o) {
  auto get = [&](const std::string& key) -> const std::string* {
    const auto it = metadata.find("hsdslam." + key);
    return it == metadata.end() ? nullptr : &it->second;
  };
  auto number = [&](const std::string& key, const std::string& text) {
    try {
      size_t used = 0;
      const double v = std::stod(text, &used);
      if (used == text.size()) return v;
    } catch (const std::exception&) {
    }
    throw std::invalid_argument(model.string() + ": metadata hsdslam." + key + " = '" + text +
                                "' is not a number");
  };
  auto triple = [&](const std::string& key, std::array<double, 3>& v) {
    if (const std::string* t = get(key)) {
      std::stringstream ss(*t);
      std::string item;
      for (int c = 0; c < 3; ++c) {
        if (!std::getline(ss, item, ',')) {
          throw std::invalid_argument(model.string() + ": metadata hsdslam." + key +
                                      " needs 3 comma-separated values");
        }
        v[c] = number(key, item);
      }
    }
  };
  if (const auto* t = get("input_height"))
    o.input_height = static_cast<int>(number("input_height", *t));
  if (const auto* t = get("input_width"))
    o.input_width = static_cast<int>(number("input_width", *t));
  if (const auto* t = get("size_multiple"))
    o.size_multiple = static_cast<int>(number("size_multiple", *t));
  if (const auto* t = get("pixel_scale")) o.pixel_scale = number("pixel_scale", *t);
  if (const auto* t = get("min_depth")) o.min_depth = number("min_depth", *t);
  if (const auto* t = get("max_depth")) o.max_depth = number("max_depth", *t);
  triple("mean", o.mean);
  triple("std", o.stddev);
  try {
    if (const auto* t = get("resize")) o.resize = ParseResizePolicy(*t);
    if (const auto* t = get("channels")) o.channels = ParseChannelOrder(*t);
    if (const auto* t = get("output")) o.output = ParseOutputKind(*t);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(model.string() + ": metadata: " + e.what());
  }
  if (const auto* t = get("metric")) o.metric = *t == "true";
}

OnnxDepthOptions DefaultOnnxOptions(const std::filesystem::path& model) {
  OnnxDepthOptions o;
  o.model = model;
  const std::string name = model.filename().string();
  if (name.find("fastdepth") != std::string::npos) o.size_multiple = 32;
  if (name.find("pydnet") != std::string::npos) o.size_multiple = 64;
  // A missing or unreadable file is reported when the network is built, with its own message.
  if (std::filesystem::is_regular_file(model)) {
    try {
      ApplyOnnxMetadata(ReadOnnxMetadata(model), model, o);
    } catch (const io::IoError&) {
    }
  }
  return o;
}

OnnxDepthNetwork::OnnxDepthNetwork(OnnxDepthOptions options) : options_(std::move(options)) {
  options_.Check();
  const auto& file = options_.model;
  if (!std::filesystem::is_regular_file(file)) throw io::IoError(file, "model file does not exist");
  try {
    net_ = cv::dnn::readNetFromONNX(file.string());
  } catch (const cv::Exception& e) {
    throw io::IoError(file, std::string("not a readable ONNX model: ") + e.what());
  }
  if (net_.empty()) throw io::IoError(file, "not a readable ONNX model (empty network)");
  const auto [b, t] = ParseBackendTarget(options_.backend, options_.target);
  net_.setPreferableBackend(b);
  net_.setPreferableTarget(t);
  const std::vector<cv::String> outs = net_.getUnconnectedOutLayersNames();
  if (options_.output_index >= static_cast<int>(outs.size())) {
    throw std::invalid_argument(file.string() + ": output_index " +
                                std::to_string(options_.output_index) + " but the model has " +
                                std::to_string(outs.size()) + " output(s)");
  }
  output_name_ = outs[static_cast<size_t>(options_.output_index)];
  // Trial run: shape problems surface now rather than on frame 0 of a long run.
  const cv::Mat blob(std::vector<int>{1, 3, options_.input_height, options_.input_width}, CV_32F,
                     cv::Scalar(0.5));
  try {
    Forward(blob);
  } catch (const cv::Exception& e) {
    throw std::invalid_argument(file.string() + ": the model cannot run on a 1x3x" +
                                std::to_string(options_.input_height) + "x" +
                                std::to_string(options_.input_width) +
                                " input (wrong rank, fixed axes or size multiple?): " + e.what());
  }
}

cv::Rect2d OnnxDepthNetwork::InputRegion(const cv::Size& image) const {
  const double w = image.width, h = image.height;
  if (options_.resize == ResizePolicy::kStretch) return {0, 0, w, h};
  const double s = std::max(options_.input_width / w, options_.input_height / h);
  const double rw = options_.input_width / s, rh = options_.input_height / s;
  const double x0 = (w - rw) / 2;
  const double y0 = options_.resize == ResizePolicy::kCenterCrop ? (h - rh) / 2 : h - rh;
  return {x0, y0, rw, rh};
}

cv::Mat OnnxDepthNetwork::Preprocess(const cv::Mat& image) const {
  if (image.empty()) throw std::invalid_argument("onnx: empty image");
  if (image.depth() != CV_8U || (image.channels() != 3 && image.channels() != 1)) {
    throw std::invalid_argument("onnx: image must be 8-bit grey or BGR");
  }
  cv::Mat bgr;
  if (image.channels() == 1) {
    cv::cvtColor(image, bgr, cv::COLOR_GRAY2BGR);
  } else {
    bgr = image;
  }
  const cv::Rect2d r = InputRegion(image.size());
  const cv::Rect roi(
      cv::Point(static_cast<int>(std::lround(r.x)), static_cast<int>(std::lround(r.y))),
      cv::Size(static_cast<int>(std::lround(r.width)), static_cast<int>(std::lround(r.height))));
  const cv::Rect clipped = roi & cv::Rect(0, 0, image.cols, image.rows);
  cv::Mat resized;
  const cv::Size net_size(options_.input_width, options_.input_height);
  const bool shrink = clipped.width > net_size.width;
  cv::resize(bgr(clipped), resized, net_size, 0, 0, shrink ? cv::INTER_AREA : cv::INTER_LINEAR);
  if (options_.channels == ChannelOrder::kRGB) cv::cvtColor(resized, resized, cv::COLOR_BGR2RGB);
  cv::Mat f;
  resized.convertTo(f, CV_32FC3, options_.pixel_scale);
  std::vector<cv::Mat> planes;
  cv::split(f, planes);
  for (int c = 0; c < 3; ++c) {
    planes[c] = (planes[c] - options_.mean[c]) / options_.stddev[c];
  }
  cv::merge(planes, f);
  return cv::dnn::blobFromImage(f, 1.0, cv::Size(), cv::Scalar(), false, false, CV_32F);
}

cv::Mat OnnxDepthNetwork::Forward(const cv::Mat& blob) {
  net_.setInput(blob);
  const cv::Mat out = net_.forward(output_name_);
  // Accept (H,W), (1,H,W) and (1,1,H,W); anything with several channels is not a depth map.
  std::vector<int> dims;
  for (int d = 0; d < out.dims; ++d) dims.push_back(out.size[d]);
  while (dims.size() > 2 && dims.front() == 1) dims.erase(dims.begin());
  if (dims.size() != 2) {
    std::string shape;
    for (int d = 0; d < out.dims; ++d) {
      if (d > 0) shape.push_back('x');
      shape.append(std::to_string(out.size[d]));
    }
    throw std::invalid_argument(options_.model.string() + ": output '" + output_name_ +
                                "' has shape " + shape + ", expected a single-channel map " +
                                "(1x1xHxW, 1xHxW or HxW)");
  }
  cv::Mat map(dims[0], dims[1], CV_32F);
  cv::Mat src(dims[0], dims[1], CV_32F, const_cast<float*>(out.ptr<float>()));
  src.copyTo(map);
  return map;
}

NetworkOutput OnnxDepthNetwork::Infer(const cv::Mat& image, double fx) {
  if (options_.output == OutputKind::kDisparity && !(fx > 0)) {
    throw std::invalid_argument("onnx: disparity output needs the camera fx");
  }
  return Postprocess(Forward(Preprocess(image)), image.size(), fx);
}

NetworkOutput OnnxDepthNetwork::Postprocess(const cv::Mat& raw, const cv::Size& image_size,
                                            double fx) const {
  if (raw.type() != CV_32FC1 || raw.empty()) {
    throw std::invalid_argument("onnx: raw output must be a non-empty CV_32FC1 map");
  }
  if (options_.output == OutputKind::kDisparity && !(fx > 0)) {
    throw std::invalid_argument("onnx: disparity output needs the camera fx");
  }
  NetworkOutput result;
  result.raw = raw;
  result.depth = cv::Mat::zeros(image_size, CV_32F);
  if (!cv::checkRange(result.raw, true, nullptr, -1e30, 1e30)) {
    spdlog::warn("{}: network output holds NaN/Inf; frame marked invalid",
                 options_.model.filename().string());
    result.valid = false;
    return result;
  }
  const cv::Rect2d region = InputRegion(image_size);
  cv::Mat d;
  switch (options_.output) {
    case OutputKind::kDepth:
      d = result.raw.clone();
      break;
    case OutputKind::kInverseDepth:
    case OutputKind::kDisparity: {
      // fx in output pixels: the region of width region.width spans raw.cols output pixels.
      const double k = options_.output == OutputKind::kInverseDepth
                           ? 1.0
                           : fx * (result.raw.cols / region.width) * options_.baseline;
      d = cv::Mat(result.raw.size(), CV_32F);
      for (int r = 0; r < d.rows; ++r) {
        const float* s = result.raw.ptr<float>(r);
        float* o = d.ptr<float>(r);
        for (int c = 0; c < d.cols; ++c) o[c] = s[c] > 0 ? static_cast<float>(k / s[c]) : 0.0f;
      }
      break;
    }
  }
  const cv::Rect roi = cv::Rect(cv::Point(static_cast<int>(std::lround(region.x)),
                                          static_cast<int>(std::lround(region.y))),
                                cv::Size(static_cast<int>(std::lround(region.width)),
                                         static_cast<int>(std::lround(region.height)))) &
                       cv::Rect(0, 0, image_size.width, image_size.height);
  cv::Mat up;
  cv::resize(d, up, roi.size(), 0, 0, cv::INTER_LINEAR);
  const float lo = static_cast<float>(options_.min_depth);
  const float hi = options_.max_depth > 0 ? static_cast<float>(options_.max_depth)
                                          : std::numeric_limits<float>::max();
  for (int r = 0; r < up.rows; ++r) {
    float* p = up.ptr<float>(r);
    for (int c = 0; c < up.cols; ++c) {
      if (!(p[c] >= lo && p[c] <= hi)) p[c] = 0.0f;
    }
  }
  up.copyTo(result.depth(roi));
  return result;
}

}  // namespace hsdslam::depth
