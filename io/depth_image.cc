#include "io/depth_image.h"

#include <cmath>

#include <opencv2/imgcodecs.hpp>

#include "io/error.h"

namespace hsdslam::io {

cv::Mat ReadDepthPng(const std::filesystem::path& file, double scale,
                     std::optional<uint16_t> invalid_raw) {
  if (!std::filesystem::exists(file)) throw IoError(file, "depth image does not exist");
  const cv::Mat raw = cv::imread(file.string(), cv::IMREAD_UNCHANGED);
  if (raw.empty()) throw IoError(file, "depth image does not decode");
  if (raw.type() != CV_16UC1) {
    throw IoError(file, "depth image must be 16-bit single channel, found type " +
                            std::to_string(raw.type()));
  }
  cv::Mat depth(raw.size(), CV_32FC1);
  const float inv = static_cast<float>(1.0 / scale);
  for (int r = 0; r < raw.rows; ++r) {
    const uint16_t* src = raw.ptr<uint16_t>(r);
    float* dst = depth.ptr<float>(r);
    for (int c = 0; c < raw.cols; ++c) {
      const bool invalid = src[c] == 0 || (invalid_raw && src[c] == *invalid_raw);
      dst[c] = invalid ? 0.0f : static_cast<float>(src[c]) * inv;
    }
  }
  return depth;
}

void WriteDepthPng(const std::filesystem::path& file, const cv::Mat& depth_m, double scale) {
  if (depth_m.type() != CV_32FC1) throw IoError(file, "depth to write must be CV_32FC1 metres");
  cv::Mat raw(depth_m.size(), CV_16UC1);
  for (int r = 0; r < depth_m.rows; ++r) {
    const float* src = depth_m.ptr<float>(r);
    uint16_t* dst = raw.ptr<uint16_t>(r);
    for (int c = 0; c < depth_m.cols; ++c) {
      const double v = static_cast<double>(src[c]) * scale;
      dst[c] = (std::isfinite(v) && v > 0) ? static_cast<uint16_t>(std::min(65535.0, std::round(v)))
                                           : uint16_t{0};
    }
  }
  if (file.has_parent_path()) std::filesystem::create_directories(file.parent_path());
  if (!cv::imwrite(file.string(), raw)) throw IoError(file, "cannot write depth image");
}

cv::Mat ReadImage(const std::filesystem::path& file, bool color) {
  if (!std::filesystem::exists(file)) throw IoError(file, "image does not exist");
  cv::Mat img = cv::imread(file.string(), color ? cv::IMREAD_COLOR : cv::IMREAD_GRAYSCALE);
  if (img.empty()) throw IoError(file, "image does not decode");
  return img;
}

void CheckImageSize(const cv::Mat& img, int width, int height, const std::filesystem::path& file,
                    const std::string& what) {
  if (img.cols != width || img.rows != height) {
    throw IoError(file, what + " is " + std::to_string(img.cols) + "x" + std::to_string(img.rows) +
                            ", expected " + std::to_string(width) + "x" + std::to_string(height));
  }
}

}  // namespace hsdslam::io
