#include "depth/stereo_depth.h"

#include <cmath>
#include <stdexcept>
#include <string>

#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace hsdslam::depth {
namespace {

cv::Mat ToGray(const cv::Mat& img) {
  if (img.channels() == 1) return img;
  cv::Mat g;
  cv::cvtColor(img, g, cv::COLOR_BGR2GRAY);
  return g;
}

// SGBM disparity (fixed point x16) as float pixels; invalid (negative) -> 0.
cv::Mat Disparity(cv::StereoSGBM& sgbm, const cv::Mat& a, const cv::Mat& b) {
  cv::Mat raw;
  sgbm.compute(a, b, raw);
  cv::Mat d(raw.size(), CV_32F);
  for (int r = 0; r < raw.rows; ++r) {
    const int16_t* s = raw.ptr<int16_t>(r);
    float* o = d.ptr<float>(r);
    for (int c = 0; c < raw.cols; ++c) o[c] = s[c] > 0 ? s[c] / 16.0f : 0.0f;
  }
  return d;
}

}  // namespace

void StereoOptions::Check() const {
  if (num_disparities <= 0 || num_disparities % 16 != 0) {
    throw std::invalid_argument("stereo: num_disparities must be a positive multiple of 16");
  }
  if (block_size < 1 || block_size % 2 == 0) {
    throw std::invalid_argument("stereo: block_size must be odd and >= 1");
  }
  if (uniqueness_ratio < 0 || speckle_window < 0 || speckle_range < 0 || pre_filter_cap < 1) {
    throw std::invalid_argument("stereo: negative SGBM parameter");
  }
  if (!(lr_max_diff > 0)) throw std::invalid_argument("stereo: lr_max_diff must be > 0");
  if (!(min_disparity_px > 0)) throw std::invalid_argument("stereo: min_disparity_px must be > 0");
  if (!(max_depth >= 0)) throw std::invalid_argument("stereo: max_depth must be >= 0");
}

StereoResult ComputeStereoDepth(const cv::Mat& left, const cv::Mat& right, double fx,
                                double baseline, const StereoOptions& options) {
  options.Check();
  if (left.empty() || right.empty()) throw std::invalid_argument("stereo: empty image");
  if (left.size() != right.size()) {
    throw std::invalid_argument("stereo: left and right images differ in size");
  }
  if (!(fx > 0) || !(baseline > 0)) {
    throw std::invalid_argument("stereo: needs fx > 0 and a baseline > 0 (is there a right camera?)");
  }
  const cv::Mat l = ToGray(left), r = ToGray(right);
  if (l.depth() != CV_8U) throw std::invalid_argument("stereo: images must be 8-bit");
  const int cn = 1;
  const int bs = options.block_size;
  auto sgbm = cv::StereoSGBM::create(0, options.num_disparities, bs, 8 * cn * bs * bs,
                                     32 * cn * bs * bs, 1, options.pre_filter_cap,
                                     options.uniqueness_ratio, options.speckle_window,
                                     options.speckle_range, cv::StereoSGBM::MODE_SGBM_3WAY);
  const cv::Mat disp_l = Disparity(*sgbm, l, r);
  // The right view's disparity is the left matcher run on the mirrored pair.
  cv::Mat lf, rf;
  cv::flip(l, lf, 1);
  cv::flip(r, rf, 1);
  cv::Mat disp_r = Disparity(*sgbm, rf, lf);
  cv::flip(disp_r, disp_r, 1);

  StereoResult out;
  out.disparity = cv::Mat::zeros(l.size(), CV_32F);
  out.depth = cv::Mat::zeros(l.size(), CV_32F);
  out.confidence = cv::Mat::zeros(l.size(), CV_32F);
  const double fb = fx * baseline;
  for (int y = 0; y < l.rows; ++y) {
    const float* dl = disp_l.ptr<float>(y);
    const float* dr = disp_r.ptr<float>(y);
    float* od = out.disparity.ptr<float>(y);
    float* oz = out.depth.ptr<float>(y);
    float* oc = out.confidence.ptr<float>(y);
    for (int x = 0; x < l.cols; ++x) {
      const float d = dl[x];
      if (!(d >= options.min_disparity_px)) continue;
      const int xr = static_cast<int>(std::lround(x - d));
      if (xr < 0 || xr >= l.cols || dr[xr] <= 0) continue;
      const double diff = std::abs(static_cast<double>(dr[xr]) - d);
      if (diff > options.lr_max_diff) continue;
      const double z = fb / d;
      if (options.max_depth > 0 && z > options.max_depth) continue;
      od[x] = d;
      oz[x] = static_cast<float>(z);
      oc[x] = static_cast<float>(1.0 - diff / (options.lr_max_diff + 1e-9) * 0.5);
    }
  }
  return out;
}

}  // namespace hsdslam::depth
