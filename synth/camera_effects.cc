#include "synth/camera_effects.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include "synth/random.h"

namespace hsdslam::synth {

namespace {

constexpr double kTwoPi = 2.0 * std::numbers::pi;

cv::Vec3f Bilinear(const cv::Mat& img, float x, float y) {
  x = std::clamp(x, 0.0f, static_cast<float>(img.cols - 1));
  y = std::clamp(y, 0.0f, static_cast<float>(img.rows - 1));
  const int x0 = std::min(static_cast<int>(x), img.cols - 2 < 0 ? 0 : img.cols - 2);
  const int y0 = std::min(static_cast<int>(y), img.rows - 2 < 0 ? 0 : img.rows - 2);
  const int x1 = std::min(x0 + 1, img.cols - 1), y1 = std::min(y0 + 1, img.rows - 1);
  const float ax = x - static_cast<float>(x0), ay = y - static_cast<float>(y0);
  const cv::Vec3f a = img.at<cv::Vec3f>(y0, x0), b = img.at<cv::Vec3f>(y0, x1);
  const cv::Vec3f c = img.at<cv::Vec3f>(y1, x0), d = img.at<cv::Vec3f>(y1, x1);
  return (a * (1 - ax) + b * ax) * (1 - ay) + (c * (1 - ax) + d * ax) * ay;
}

// Phases of the slow drifts: fixed per sequence seed.
double Phase(uint64_t seed, uint64_t k) {
  std::mt19937_64 rng(HashCombine(seed, 0x7068617365ULL, k));  // "phase"
  return Uniform(rng, 0.0, kTwoPi);
}

}  // namespace

RealismOptions RealismOptions::Clean() {
  RealismOptions o;
  o.read_noise = 0;
  o.shot_noise = 0;
  o.exposure_drift = 0;
  o.white_balance_drift = 0;
  o.vignetting = 0;
  o.shutter_s = 0;
  o.lidar_range_noise_m = 0;
  return o;
}

bool RealismOptions::IsClean() const {
  return read_noise == 0 && shot_noise == 0 && exposure_drift == 0 && white_balance_drift == 0 &&
         vignetting == 0 && shutter_s == 0 && lidar_range_noise_m == 0;
}

void RealismOptions::Check() const {
  auto in = [](double v, double lo, double hi, const char* name) {
    if (!(v >= lo && v <= hi)) {
      throw std::invalid_argument(std::string("RealismOptions: ") + name + " must be in [" +
                                  std::to_string(lo) + ", " + std::to_string(hi) + "]");
    }
  };
  in(read_noise, 0, 50, "read_noise");
  in(shot_noise, 0, 5, "shot_noise");
  in(exposure_drift, 0, 0.5, "exposure_drift");
  in(white_balance_drift, 0, 0.3, "white_balance_drift");
  in(vignetting, 0, 0.9, "vignetting");
  in(shutter_s, 0, 0.1, "shutter_s");
  in(lidar_range_noise_m, 0, 0.5, "lidar_range_noise_m");
}

void PredictedDepthOptions::Check() const {
  auto in = [](double v, double lo, double hi, const char* name) {
    if (!(v >= lo && v <= hi)) {
      throw std::invalid_argument(std::string("PredictedDepthOptions: ") + name + " must be in [" +
                                  std::to_string(lo) + ", " + std::to_string(hi) + "]");
    }
  };
  in(scale_error, 0, 0.9, "scale_error");
  in(distortion, 0, 0.5, "distortion");
  in(edge_blur_px, 0, 50, "edge_blur_px");
  in(range_error, 0, 1, "range_error");
  in(max_depth_m, 1, 255, "max_depth_m");
}

cv::Mat FormImage(const cv::Mat& radiance, const cv::Mat& depth, const geometry::PinholeCamera& camera,
                  const geometry::SE3& T_now_open, double t, const RealismOptions& o, uint64_t seed,
                  uint64_t stream) {
  o.Check();
  const int W = radiance.cols, H = radiance.rows;
  const bool blur = o.shutter_s > 0;
  const double gain = 1.0 + o.exposure_drift * (0.7 * std::sin(kTwoPi * t / 11.0 + Phase(seed, 0)) +
                                                0.3 * std::sin(kTwoPi * t / 4.3 + Phase(seed, 1)));
  const double wb_r = 1.0 + o.white_balance_drift * std::sin(kTwoPi * t / 13.0 + Phase(seed, 2));
  const double wb_b = 1.0 + o.white_balance_drift * std::sin(kTwoPi * t / 9.0 + Phase(seed, 3));
  const float gains[3] = {static_cast<float>(gain * wb_r), static_cast<float>(gain),
                          static_cast<float>(gain * wb_b)};
  const Eigen::Matrix3f R = T_now_open.RotationMatrix().cast<float>();
  const Eigen::Vector3f tr = T_now_open.Translation().cast<float>();
  const float fx = static_cast<float>(camera.fx()), fy = static_cast<float>(camera.fy());
  const float cx = static_cast<float>(camera.cx()), cy = static_cast<float>(camera.cy());
  const float corner2 = std::max(cx * cx, (W - cx) * (W - cx)) / (fx * fx) +
                        std::max(cy * cy, (H - cy) * (H - cy)) / (fy * fy);
  cv::Mat out(H, W, CV_8UC3);
  tbb::parallel_for(tbb::blocked_range<int>(0, H, 8), [&](const tbb::blocked_range<int>& rows) {
    for (int r = rows.begin(); r < rows.end(); ++r) {
      std::mt19937_64 rng(HashCombine(seed, stream, static_cast<uint64_t>(r)));
      const float* d = depth.ptr<float>(r);
      auto* dst = out.ptr<cv::Vec3b>(r);
      for (int c = 0; c < W; ++c) {
        cv::Vec3f v = radiance.at<cv::Vec3f>(r, c);
        const float xn = (static_cast<float>(c) - cx) / fx, yn = (static_cast<float>(r) - cy) / fy;
        if (blur) {
          // Where this surface point was when the shutter opened; sky moves with rotation only.
          const Eigen::Vector3f ray(xn, yn, 1.0f);
          Eigen::Vector3f q = d[c] > 0 ? Eigen::Vector3f(R.transpose() * (ray * d[c] - tr))
                                       : Eigen::Vector3f(R.transpose() * ray);
          if (q.z() > 1e-3f) {
            const float u0 = fx * q.x() / q.z() + cx, v0 = fy * q.y() / q.z() + cy;
            const float du = u0 - static_cast<float>(c), dv = v0 - static_cast<float>(r);
            if (du * du + dv * dv > 0.01f) {
              v = (v + Bilinear(radiance, static_cast<float>(c) + 0.5f * du, static_cast<float>(r) + 0.5f * dv) +
                   Bilinear(radiance, u0, v0)) * (1.0f / 3.0f);
            }
          }
        }
        const float vig = 1.0f - static_cast<float>(o.vignetting) * (xn * xn + yn * yn) / corner2;
        for (int ch = 0; ch < 3; ++ch) {
          double level = 255.0 * v[ch] * gains[ch] * vig;
          if (o.read_noise > 0 || o.shot_noise > 0) {
            const double sigma = std::sqrt(o.read_noise * o.read_noise + o.shot_noise * std::max(0.0, level));
            level += sigma * NormalFast(rng);
          }
          // Output is BGR, radiance RGB.
          dst[c][2 - ch] = static_cast<uint8_t>(std::clamp(level + 0.5, 0.0, 255.0));
        }
      }
    }
  });
  return out;
}

double PredictedDepthScale(const PredictedDepthOptions& options, uint64_t seed) {
  std::mt19937_64 rng(HashCombine(seed, 0x7363616c65ULL));  // "scale"
  return 1.0 + options.scale_error * Uniform(rng, -1.0, 1.0);
}

cv::Mat PredictDepth(const cv::Mat& depth, const PredictedDepthOptions& o, uint64_t seed, size_t frame) {
  o.Check();
  const int W = depth.cols, H = depth.rows;
  cv::Mat inv(depth.size(), CV_32FC1);
  for (int r = 0; r < H; ++r) {
    for (int c = 0; c < W; ++c) {
      const float d = depth.at<float>(r, c);
      inv.at<float>(r, c) = d > 0 ? 1.0f / d : 0.0f;  // sky = infinitely far
    }
  }
  const double sigma = o.edge_blur_px * W / 1241.0;
  if (sigma > 0.05) cv::GaussianBlur(inv, inv, cv::Size(0, 0), sigma, sigma, cv::BORDER_REPLICATE);
  const double scale = PredictedDepthScale(o, seed);
  std::mt19937_64 rng(HashCombine(seed, 0x6469737450ULL));  // sequence-fixed distortion shape
  double fxq[3], fyq[3], ph[3], drift[3];
  for (int k = 0; k < 3; ++k) {
    fxq[k] = Uniform(rng, 0.3, 1.2);
    fyq[k] = Uniform(rng, 0.3, 1.2);
    ph[k] = Uniform(rng, 0.0, kTwoPi);
    drift[k] = Uniform(rng, -0.05, 0.05);  // the field changes slowly from frame to frame
  }
  const uint64_t noise_seed = HashCombine(seed, 0x72616e6765ULL, frame);  // "range"
  const auto fr = static_cast<double>(frame);
  // cos(a(x) + b(y)) = cos a cos b - sin a sin b: separable, so tabulate per column and row.
  std::vector<double> cx(3 * W), sx(3 * W), cy(3 * H), sy(3 * H);
  for (int k = 0; k < 3; ++k) {
    for (int c = 0; c < W; ++c) {
      const double a = kTwoPi * fxq[k] * c / W + ph[k] + drift[k] * fr;
      cx[k * W + c] = std::cos(a);
      sx[k * W + c] = std::sin(a);
    }
    for (int r = 0; r < H; ++r) {
      const double b = kTwoPi * fyq[k] * r / H;
      cy[k * H + r] = std::cos(b);
      sy[k * H + r] = std::sin(b);
    }
  }
  cv::Mat out(depth.size(), CV_32FC1);
  for (int r = 0; r < H; ++r) {
    const double y = static_cast<double>(r) / H;
    for (int c = 0; c < W; ++c) {
      const float d_true = depth.at<float>(r, c);
      const float ib = inv.at<float>(r, c);
      if (!(d_true > 0) || !(ib > 0)) {
        out.at<float>(r, c) = 0.0f;
        continue;
      }
      const double x = static_cast<double>(c) / W;
      double field = 0;
      for (int k = 0; k < 3; ++k) {
        field += (cx[k * W + c] * cy[k * H + r] - sx[k * W + c] * sy[k * H + r]) / 3.0;
      }
      const double d = 1.0 / ib;
      const double n = ValueNoise2(static_cast<float>(x * 8), static_cast<float>(y * 4), noise_seed);
      const double pred = scale * d * (1.0 + o.distortion * field) * (1.0 + o.range_error * (d / 20.0) * n);
      out.at<float>(r, c) = static_cast<float>(std::clamp(pred, 0.1, o.max_depth_m));
    }
  }
  return out;
}

}  // namespace hsdslam::synth
