#include "dense/prediction.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include <tbb/parallel_for.h>

namespace hsdslam::dense {
namespace {

constexpr int kBandRows = 16;
constexpr float kTieBreak = 1e-3f;  // relative depth slack that counts as coplanar
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

struct Splat {
  SurfelHandle handle;
  Eigen::Vector3f p;  // camera frame
  Eigen::Vector3f n;  // camera frame
  float r2;
  int u0, u1, v0, v1;  // inclusive pixel bounds
};

}  // namespace

void PredictionOptions::Check() const {
  if (!(min_depth > 0.0f) || !(max_depth > min_depth)) {
    throw std::invalid_argument("PredictionOptions: need 0 < min_depth < max_depth");
  }
  if (min_confidence < 0.0f) {
    throw std::invalid_argument("PredictionOptions: min_confidence must be >= 0");
  }
  if (max_footprint_px < 1) {
    throw std::invalid_argument("PredictionOptions: max_footprint_px must be >= 1");
  }
}

size_t ModelPrediction::ValidPixels() const {
  return static_cast<size_t>(
      std::count_if(index.begin(), index.end(), [](SurfelHandle h) { return h != kNoSurfel; }));
}

ModelPrediction Predict(const SurfelMap& map, const geometry::PinholeCamera& camera,
                        const geometry::SE3& T_world_cam, int now,
                        const PredictionOptions& options) {
  options.Check();
  if (!camera.distortion().IsZero()) {
    throw std::invalid_argument("dense::Predict: the camera must be undistorted");
  }
  const int W = camera.width(), H = camera.height();
  ModelPrediction out;
  out.width = W;
  out.height = H;
  out.vertex = cv::Mat(H, W, CV_32FC3, cv::Scalar::all(kNaN));
  out.normal = cv::Mat(H, W, CV_32FC3, cv::Scalar::all(kNaN));
  out.color = cv::Mat(H, W, CV_8UC3, cv::Scalar::all(0));
  out.intensity = cv::Mat(H, W, CV_32F, cv::Scalar(kNaN));
  out.confidence = cv::Mat(H, W, CV_32F, cv::Scalar(0));
  out.radius = cv::Mat(H, W, CV_32F, cv::Scalar(0));
  out.t0 = cv::Mat(H, W, CV_32S, cv::Scalar(-1));
  out.index.assign(static_cast<size_t>(W) * H, kNoSurfel);

  const std::vector<uint32_t> blocks = map.BlocksInView(
      camera, T_world_cam, options.min_depth, options.max_depth, now, options.mode);
  out.blocks_visited = blocks.size();
  const geometry::SE3 T_cam_world = T_world_cam.Inverse();
  const Eigen::Matrix3f R = T_cam_world.RotationMatrix().cast<float>();
  const Eigen::Vector3f t = T_cam_world.Translation().cast<float>();
  const float fx = static_cast<float>(camera.fx()), fy = static_cast<float>(camera.fy());
  const float cx = static_cast<float>(camera.cx()), cy = static_cast<float>(camera.cy());
  const int window = map.options().time_window;

  // Pass 1 (parallel over blocks): project the candidates and bound their footprints.
  std::vector<std::vector<Splat>> splats(blocks.size());
  tbb::parallel_for(size_t{0}, blocks.size(), [&](size_t bi) {
    const uint32_t b = blocks[bi];
    const auto& surfels = map.block(b).surfels;
    auto& mine = splats[bi];
    for (uint32_t slot = 0; slot < surfels.size(); ++slot) {
      const Surfel& s = surfels[slot];
      if (s.confidence < options.min_confidence) continue;
      const bool active = now - s.t <= window;
      if (options.mode == TimeFilter::kActive && !active) continue;
      if (options.mode == TimeFilter::kInactive && active) continue;
      const Eigen::Vector3f p = R * s.position + t;
      if (p.z() < options.min_depth || p.z() > options.max_depth) continue;
      // Clamped so that the integer conversions below stay defined for any position.
      const float uc = std::clamp(fx * p.x() / p.z() + cx, -1e6f, 1e6f);
      const float vc = std::clamp(fy * p.y() / p.z() + cy, -1e6f, 1e6f);
      // Projected disc radius, slightly enlarged for perspective (the near rim is at z - r).
      const float ext =
          std::min<float>(static_cast<float>(options.max_footprint_px),
                          std::max(fx, fy) * s.radius / std::max(p.z() - s.radius, 0.5f * p.z())) +
          0.5f;
      const int u0 = std::max(0, static_cast<int>(std::floor(uc - ext)));
      const int u1 = std::min(W - 1, static_cast<int>(std::ceil(uc + ext)));
      const int v0 = std::max(0, static_cast<int>(std::floor(vc - ext)));
      const int v1 = std::min(H - 1, static_cast<int>(std::ceil(vc + ext)));
      if (u0 > u1 || v0 > v1) continue;
      mine.push_back({MakeHandle(b, slot), p, R * s.normal, s.radius * s.radius, u0, u1, v0, v1});
    }
  });
  for (const auto& v : splats) out.surfels_visited += v.size();

  // Pass 2 (parallel over bands of rows): z-buffered disc rasterisation. Each band owns its rows,
  // and visits splats in a fixed order, so the result does not depend on scheduling.
  const int bands = (H + kBandRows - 1) / kBandRows;
  std::vector<std::vector<const Splat*>> band_splats(bands);
  for (const auto& list : splats) {
    for (const Splat& sp : list) {
      for (int band = sp.v0 / kBandRows; band <= sp.v1 / kBandRows; ++band) {
        band_splats[band].push_back(&sp);
      }
    }
  }
  cv::Mat zbuf(H, W, CV_32F, cv::Scalar(std::numeric_limits<float>::infinity()));
  tbb::parallel_for(0, bands, [&](int band) {
    const int r0 = band * kBandRows, r1 = std::min(H, r0 + kBandRows) - 1;
    {
      for (const Splat* sp_ptr : band_splats[band]) {
        const Splat& sp = *sp_ptr;
        const float np = sp.n.dot(sp.p);
        for (int v = std::max(sp.v0, r0); v <= std::min(sp.v1, r1); ++v) {
          float* z_row = zbuf.ptr<float>(v);
          const float dy = (static_cast<float>(v) - cy) / fy;
          for (int u = sp.u0; u <= sp.u1; ++u) {
            const Eigen::Vector3f d((static_cast<float>(u) - cx) / fx, dy, 1.0f);
            const float nd = sp.n.dot(d);
            if (std::abs(nd) < 1e-6f) continue;
            const float lambda = np / nd;  // depth of the ray-plane intersection
            if (!(lambda > 0.0f)) continue;
            const Eigen::Vector3f x = lambda * d;
            const float off2 = (x - sp.p).squaredNorm();
            if (off2 > sp.r2) continue;
            // Among (nearly) coplanar discs the one centred nearest the ray wins: each surfel
            // then owns the pixels around its centre, which fusion relies on.
            const float key = lambda * (1.0f + kTieBreak * off2 / sp.r2);
            if (key >= z_row[u]) continue;
            z_row[u] = key;
            out.index[static_cast<size_t>(v) * W + u] = sp.handle;
            out.vertex.at<cv::Vec3f>(v, u) = cv::Vec3f(x.x(), x.y(), x.z());
          }
        }
      }
    }
    // Attributes once per pixel, from the winning surfel.
    for (int v = r0; v <= r1; ++v) {
      for (int u = 0; u < W; ++u) {
        const SurfelHandle h = out.index[static_cast<size_t>(v) * W + u];
        if (h == kNoSurfel) continue;
        const Surfel& s = map.Get(h);
        const Eigen::Vector3f n = R * s.normal;
        out.normal.at<cv::Vec3f>(v, u) = cv::Vec3f(n.x(), n.y(), n.z());
        out.color.at<cv::Vec3b>(v, u) = cv::Vec3b(s.color[2], s.color[1], s.color[0]);
        out.intensity.at<float>(v, u) =
            (0.299f * s.color[0] + 0.587f * s.color[1] + 0.114f * s.color[2]) / 255.0f;
        out.confidence.at<float>(v, u) = s.confidence;
        out.radius.at<float>(v, u) = s.radius;
        out.t0.at<int32_t>(v, u) = s.t0;
      }
    }
  });
  return out;
}

}  // namespace hsdslam::dense
