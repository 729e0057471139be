#include "dense/render.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <vector>

#include <opencv2/imgcodecs.hpp>

#include "dense/prediction.h"
#include "io/error.h"

namespace hsdslam::dense {
namespace {

constexpr double kDegToRad = 3.14159265358979323846 / 180.0;

float MinConfidence(const SurfelMap& map, const RenderOptions& o) {
  return o.min_confidence < 0.0f ? map.options().c_stable : o.min_confidence;
}

// A copy of the surfels that pass the confidence filter, each disc at least min_radius_px wide
// at its depth in the given camera (surfels behind it are left out).
SurfelMap InflatedCopy(const SurfelMap& map, const geometry::PinholeCamera& camera,
                       const geometry::SE3& T_world_cam, const RenderOptions& o) {
  SurfelMap copy(map.options());
  const float min_conf = MinConfidence(map, o);
  const geometry::SE3 T_cam_world = T_world_cam.Inverse();
  const Eigen::Matrix3f R = T_cam_world.RotationMatrix().cast<float>();
  const Eigen::Vector3f t = T_cam_world.Translation().cast<float>();
  const float per_m = o.min_radius_px / static_cast<float>(std::max(camera.fx(), camera.fy()));
  map.ForEach([&](const Surfel& s) {
    if (s.confidence < min_conf) return;
    const float z = (R * s.position + t).z();
    if (!(z > 0.0f)) return;
    Surfel c = s;
    c.radius = std::max(c.radius, per_m * z);
    copy.Add(c);
  });
  return copy;
}

double Quantile(std::vector<double> v, double q) {
  const auto k = static_cast<std::ptrdiff_t>(std::lround(q * (v.size() - 1)));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[static_cast<size_t>(k)];
}

}  // namespace

void RenderOptions::Check() const {
  if (!(max_depth > 0.1f) || !std::isfinite(max_depth)) {
    throw std::invalid_argument("RenderOptions: max_depth must be finite and > 0.1 m");
  }
  if (!(min_radius_px >= 0.0f) || min_radius_px > 16.0f) {
    throw std::invalid_argument("RenderOptions: min_radius_px must be in [0, 16]");
  }
}

void BirdseyeOptions::Check() const {
  render.Check();
  if (width_px < 16 || width_px > 16384 || max_height_px < 16 || max_height_px > 16384) {
    throw std::invalid_argument("BirdseyeOptions: image sides must be in 16..16384 pixels");
  }
  if (!(fov_deg > 0.1 && fov_deg < 120.0)) {
    throw std::invalid_argument("BirdseyeOptions: fov_deg must be in (0.1, 120)");
  }
  if (!(extent_quantile >= 0.0 && extent_quantile < 0.5) || !(margin >= 0.0 && margin <= 1.0)) {
    throw std::invalid_argument("BirdseyeOptions: extent_quantile in [0, 0.5), margin in [0, 1]");
  }
}

cv::Mat RenderView(const SurfelMap& map, const geometry::PinholeCamera& camera,
                   const geometry::SE3& T_world_cam, const RenderOptions& options) {
  options.Check();
  PredictionOptions po;
  po.mode = TimeFilter::kAll;
  po.max_depth = options.max_depth;
  po.min_confidence = MinConfidence(map, options);
  const ModelPrediction pred =
      options.min_radius_px > 0.0f
          ? Predict(InflatedCopy(map, camera, T_world_cam, options), camera, T_world_cam, 0, po)
          : Predict(map, camera, T_world_cam, 0, po);
  cv::Mat image(camera.height(), camera.width(), CV_8UC3, options.background);
  for (int v = 0; v < camera.height(); ++v) {
    for (int u = 0; u < camera.width(); ++u) {
      if (pred.IndexAt(u, v) != kNoSurfel) {
        image.at<cv::Vec3b>(v, u) = pred.color.at<cv::Vec3b>(v, u);
      }
    }
  }
  return image;
}

BirdseyeView RenderBirdseye(const SurfelMap& map, const Eigen::Vector3d& up_world,
                            const BirdseyeOptions& options) {
  options.Check();
  if (!(up_world.norm() > 1e-9) || !up_world.allFinite()) {
    throw std::invalid_argument("RenderBirdseye: up_world must be a finite non-zero vector");
  }
  BirdseyeView view;
  const Eigen::Vector3d up = up_world.normalized();
  // Ground axes: the world axis least aligned with up, made orthogonal to it, and up x that.
  Eigen::Vector3d e = Eigen::Vector3d::UnitX();
  if (std::abs(e.dot(up)) > 0.9) e = Eigen::Vector3d::UnitZ();
  Eigen::Vector3d ax = (e - e.dot(up) * up).normalized();
  Eigen::Vector3d ay = (-up).cross(ax);  // camera z = -up, y = z x x

  const float min_conf = MinConfidence(map, options.render);
  std::vector<double> pa, pb, ph;
  map.ForEach([&](const Surfel& s) {
    if (s.confidence < min_conf) return;
    const Eigen::Vector3d p = s.position.cast<double>();
    pa.push_back(p.dot(ax));
    pb.push_back(p.dot(ay));
    ph.push_back(p.dot(up));
  });
  if (pa.empty()) return view;
  const double q = options.extent_quantile;
  double a0 = Quantile(pa, q), a1 = Quantile(pa, 1.0 - q);
  double b0 = Quantile(pb, q), b1 = Quantile(pb, 1.0 - q);
  const double h_mid = Quantile(ph, 0.5), h_top = Quantile(ph, 1.0 - q);
  if (b1 - b0 > a1 - a0) {
    // The image's long side along the map's long side: x <- y, y <- z x y = -x.
    ax = ay;
    ay = (-up).cross(ax);
    std::swap(a0, b0);
    std::swap(a1, b1);
    const double lo = -b1;
    b1 = -b0;
    b0 = lo;
  }
  const double ext_x = std::max(1e-3, (a1 - a0) * (1.0 + 2.0 * options.margin));
  const double ext_y = std::max(1e-3, (b1 - b0) * (1.0 + 2.0 * options.margin));
  const double pix = std::max(ext_x / options.width_px, ext_y / options.max_height_px);
  const int W = std::max(16, static_cast<int>(std::ceil(ext_x / pix)));
  const int H = std::max(16, static_cast<int>(std::ceil(ext_y / pix)));
  // Distance to the mid-height plane so that the extent fills the field of view; always above
  // the top of the map.
  const double half_fov = 0.5 * options.fov_deg * kDegToRad;
  const double dist =
      std::max(0.5 * std::max(ext_x, ext_y) / std::tan(half_fov), h_top - h_mid + 1.0);
  const double f = dist / pix;
  view.camera = geometry::PinholeCamera(W, H, f, f, 0.5 * (W - 1), 0.5 * (H - 1));
  const Eigen::Vector3d centre = 0.5 * (a0 + a1) * ax + 0.5 * (b0 + b1) * ay + (h_mid + dist) * up;
  Eigen::Matrix3d R;
  R.col(0) = ax;
  R.col(1) = ay;
  R.col(2) = -up;
  view.T_world_cam = geometry::SE3(geometry::SO3(R), centre);
  view.metres_per_px = pix;
  RenderOptions ro = options.render;
  ro.max_depth = static_cast<float>(std::max<double>(ro.max_depth, 2.0 * dist + 1e3));
  ro.max_depth = std::min(ro.max_depth, 1e7f);
  view.image = RenderView(map, view.camera, view.T_world_cam, ro);
  return view;
}

void WritePng(const std::filesystem::path& path, const cv::Mat& image) {
  if (image.empty()) throw io::IoError(path, "nothing to write (empty image)");
  bool ok = false;
  try {
    ok = cv::imwrite(path.string(), image);
  } catch (const cv::Exception& e) {
    throw io::IoError(path, std::string("cannot write PNG: ") + e.what());
  }
  if (!ok) throw io::IoError(path, "cannot write PNG");
}

}  // namespace hsdslam::dense
