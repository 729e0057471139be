#include "depth/depth_colormap.h"

#include <algorithm>
#include <vector>

#include <opencv2/imgproc.hpp>

namespace hsdslam::depth {

// Inverse depth between its 2nd and 98th percentiles as a colour map; invalid pixels black.
cv::Mat ColorizeDepth(const cv::Mat& depth) {
  std::vector<float> inv;
  inv.reserve(depth.total());
  for (int r = 0; r < depth.rows; ++r) {
    const float* d = depth.ptr<float>(r);
    for (int c = 0; c < depth.cols; ++c) {
      if (d[c] > 0) inv.push_back(1.0f / d[c]);
    }
  }
  cv::Mat out = cv::Mat::zeros(depth.size(), CV_8UC3);
  if (inv.empty()) return out;
  auto pct = [&](double p) {
    auto it = inv.begin() + static_cast<std::ptrdiff_t>(p * static_cast<double>(inv.size() - 1));
    std::nth_element(inv.begin(), it, inv.end());
    return *it;
  };
  const float lo = pct(0.02), hi = pct(0.98);
  const float span = std::max(hi - lo, 1e-6f);
  cv::Mat grey(depth.size(), CV_8U, cv::Scalar(0));
  for (int r = 0; r < depth.rows; ++r) {
    const float* d = depth.ptr<float>(r);
    uint8_t* g = grey.ptr<uint8_t>(r);
    for (int c = 0; c < depth.cols; ++c) {
      if (d[c] > 0) g[c] = cv::saturate_cast<uint8_t>(255.0f * (1.0f / d[c] - lo) / span);
    }
  }
  cv::applyColorMap(grey, out, cv::COLORMAP_MAGMA);
  out.setTo(cv::Scalar(0, 0, 0), depth <= 0);
  return out;
}

}  // namespace hsdslam::depth
