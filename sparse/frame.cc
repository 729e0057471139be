#include "sparse/frame.h"

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace hsdslam::sparse {

std::shared_ptr<const Calibration> Calibration::Create(const geometry::PinholeCamera& camera,
                                                       double baseline, double th_depth_factor,
                                                       const OrbExtractor& extractor,
                                                       double depth_edge_threshold,
                                                       double depth_weight) {
  if (auto why = camera.Validate()) throw std::invalid_argument("sparse: bad camera: " + *why);
  if (!(baseline > 0.0)) throw std::invalid_argument("sparse: baseline must be > 0");
  if (!(th_depth_factor > 0.0)) throw std::invalid_argument("sparse: ThDepth must be > 0");
  if (!(depth_weight > 0.0)) throw std::invalid_argument("sparse: depth_weight must be > 0");
  if (!(depth_edge_threshold >= 0.0)) {
    throw std::invalid_argument("sparse: depth_edge_threshold must be >= 0");
  }
  auto c = std::make_shared<Calibration>();
  c->depth_edge_threshold = depth_edge_threshold;
  c->camera = camera;
  c->fx = camera.fx();
  c->fy = camera.fy();
  c->cx = camera.cx();
  c->cy = camera.cy();
  c->baseline = baseline;
  c->bf = depth_weight * baseline * camera.fx();
  c->th_depth = th_depth_factor * baseline;
  const double w = camera.width(), h = camera.height();
  if (camera.distortion().IsZero()) {
    c->min_x = 0;
    c->max_x = w;
    c->min_y = 0;
    c->max_y = h;
  } else {
    // Bounds of the undistorted image corners, as ORB-SLAM computes them.
    std::vector<geometry::Vec2> corners = {{0, 0}, {w, 0}, {0, h}, {w, h}};
    std::vector<geometry::Vec2> un;
    for (const auto& p : corners) {
      const geometry::Vec2 xd((p.x() - c->cx) / c->fx, (p.y() - c->cy) / c->fy);
      const geometry::Vec2 xn = camera.Undistort(xd);
      un.emplace_back(xn.x() * c->fx + c->cx, xn.y() * c->fy + c->cy);
    }
    c->min_x = std::min(un[0].x(), un[2].x());
    c->max_x = std::max(un[1].x(), un[3].x());
    c->min_y = std::min(un[0].y(), un[1].y());
    c->max_y = std::max(un[2].y(), un[3].y());
  }
  c->grid_inv_width = kGridCols / (c->max_x - c->min_x);
  c->grid_inv_height = kGridRows / (c->max_y - c->min_y);
  c->num_levels = extractor.NumLevels();
  c->scale_factors = extractor.ScaleFactors();
  c->level_sigma2 = extractor.LevelSigma2();
  c->inv_level_sigma2 = extractor.InvLevelSigma2();
  c->scale_factor = c->scale_factors.size() > 1 ? c->scale_factors[1] : 1.0;
  c->log_scale_factor = std::log(c->scale_factor);
  return c;
}

std::vector<int> Features::FeaturesInArea(double x, double y, double r, int min_level,
                                          int max_level) const {
  std::vector<int> out;
  const Calibration& c = *calib;
  const int min_cx =
      std::max(0, static_cast<int>(std::floor((x - c.min_x - r) * c.grid_inv_width)));
  const int max_cx =
      std::min(kGridCols - 1, static_cast<int>(std::ceil((x - c.min_x + r) * c.grid_inv_width)));
  const int min_cy =
      std::max(0, static_cast<int>(std::floor((y - c.min_y - r) * c.grid_inv_height)));
  const int max_cy =
      std::min(kGridRows - 1, static_cast<int>(std::ceil((y - c.min_y + r) * c.grid_inv_height)));
  if (min_cx >= kGridCols || max_cx < 0 || min_cy >= kGridRows || max_cy < 0) return out;
  for (int ix = min_cx; ix <= max_cx; ++ix) {
    for (int iy = min_cy; iy <= max_cy; ++iy) {
      for (int idx : grid[ix * kGridRows + iy]) {
        const cv::KeyPoint& kp = keys_un[idx];
        if (min_level >= 0 && kp.octave < min_level) continue;
        if (max_level >= 0 && kp.octave > max_level) continue;
        if (std::abs(kp.pt.x - x) < r && std::abs(kp.pt.y - y) < r) out.push_back(idx);
      }
    }
  }
  return out;
}

std::optional<Eigen::Vector3d> Features::UnprojectCam(size_t i) const {
  const float z = depth[i];
  if (!(z > 0.0f)) return std::nullopt;
  const Calibration& c = *calib;
  const double u = keys_un[i].pt.x, v = keys_un[i].pt.y;
  return Eigen::Vector3d((u - c.cx) * z / c.fx, (v - c.cy) * z / c.fy, z);
}

void Features::AssignToGrid() {
  const Calibration& c = *calib;
  grid.assign(static_cast<size_t>(kGridCols * kGridRows), {});
  for (size_t i = 0; i < keys_un.size(); ++i) {
    const cv::KeyPoint& kp = keys_un[i];
    // floor (ORB-SLAM rounds, which drops the last half cell of the image).
    const int gx = static_cast<int>(std::floor((kp.pt.x - c.min_x) * c.grid_inv_width));
    const int gy = static_cast<int>(std::floor((kp.pt.y - c.min_y) * c.grid_inv_height));
    // Keypoints undistorted outside the image are not indexed.
    if (gx < 0 || gx >= kGridCols || gy < 0 || gy >= kGridRows) continue;
    grid[gx * kGridRows + gy].push_back(static_cast<int>(i));
  }
}

void Features::ComputeBow(const Vocabulary& vocabulary, int levels_up) {
  if (has_bow) return;
  bow.clear();
  feature_vector.clear();
  if (!descriptors.empty()) vocabulary.Transform(descriptors, &bow, &feature_vector, levels_up);
  has_bow = true;
}

// FAST corners sit on silhouettes, and the depth read there is as often the background's as the
// object's: on rendered drives that made every tracked motion ~1 % too long. On a plane inverse
// depth is affine in the pixel coordinates, so its second difference along the four directions
// through the pixel is zero; a jump or a hole within `step` pixels makes it large.
bool IsDepthEdge(const cv::Mat& depth, int u, int v, int step, double threshold) {
  const auto inv = [&](int uu, int vv) {
    uu = std::clamp(uu, 0, depth.cols - 1);
    vv = std::clamp(vv, 0, depth.rows - 1);
    const float d = depth.at<float>(vv, uu);
    return std::isfinite(d) && d > 0.0f ? 1.0 / d : -1.0;
  };
  const double c = inv(u, v);
  if (c <= 0) return true;
  constexpr int kDirs[4][2] = {{1, 0}, {0, 1}, {1, 1}, {1, -1}};
  for (const auto& dir : kDirs) {
    const double a = inv(u - step * dir[0], v - step * dir[1]);
    const double b = inv(u + step * dir[0], v + step * dir[1]);
    if (a <= 0 || b <= 0) return true;
    if (std::abs(a + b - 2.0 * c) > threshold * c) return true;
  }
  return false;
}

std::shared_ptr<Features> ExtractFeatures(const cv::Mat& gray, const cv::Mat& depth,
                                          const OrbExtractor& extractor,
                                          std::shared_ptr<const Calibration> calib,
                                          std::string* warning) {
  if (gray.empty() || gray.type() != CV_8UC1) {
    throw std::invalid_argument("sparse: the grey image must be a non-empty CV_8UC1 image");
  }
  auto f = std::make_shared<Features>();
  f->calib = calib;
  const Calibration& c = *calib;
  extractor.Extract(gray, &f->keys, &f->descriptors);
  const size_t n = f->keys.size();

  // Undistort the keypoints (identity for a rectified camera).
  f->keys_un = f->keys;
  if (!c.camera.distortion().IsZero()) {
    for (size_t i = 0; i < n; ++i) {
      const geometry::Vec2 xd((f->keys[i].pt.x - c.cx) / c.fx, (f->keys[i].pt.y - c.cy) / c.fy);
      const geometry::Vec2 xn = c.camera.Undistort(xd);
      f->keys_un[i].pt = cv::Point2f(static_cast<float>(xn.x() * c.fx + c.cx),
                                     static_cast<float>(xn.y() * c.fy + c.cy));
    }
  }

  // Depth is read at the distorted pixel (where the sensor measured it).
  f->depth.assign(n, -1.0f);
  f->u_right.assign(n, -1.0f);
  bool use_depth = !depth.empty();
  if (use_depth &&
      (depth.type() != CV_32FC1 || depth.rows != gray.rows || depth.cols != gray.cols)) {
    if (warning != nullptr) {
      *warning = "depth map of size " + std::to_string(depth.cols) + "x" +
                 std::to_string(depth.rows) + " (type " + std::to_string(depth.type()) +
                 ") does not match the " + std::to_string(gray.cols) + "x" +
                 std::to_string(gray.rows) + " image; depth ignored for this frame";
    }
    use_depth = false;
  }
  if (use_depth) {
    for (size_t i = 0; i < n; ++i) {
      const int u = static_cast<int>(std::lround(f->keys[i].pt.x));
      const int v = static_cast<int>(std::lround(f->keys[i].pt.y));
      if (u < 0 || v < 0 || u >= depth.cols || v >= depth.rows) continue;
      const float d = depth.at<float>(v, u);
      // A keypoint of pyramid level l is only located to about scale^l pixels.
      const int step = std::max(
          1, static_cast<int>(std::lround(c.scale_factors[static_cast<size_t>(
                 std::clamp(f->keys[i].octave, 0, c.num_levels - 1))])));
      if (c.depth_edge_threshold > 0 && IsDepthEdge(depth, u, v, step, c.depth_edge_threshold)) {
        continue;
      }
      if (std::isfinite(d) && d > 0.0f) {
        f->depth[i] = d;
        f->u_right[i] = static_cast<float>(f->keys_un[i].pt.x - c.bf / d);
      }
    }
  }

  f->AssignToGrid();
  return f;
}

Frame::Frame(std::shared_ptr<Features> features, size_t index_in, double timestamp_in)
    : index(index_in), timestamp(timestamp_in), features_(std::move(features)) {
  map_points.assign(N(), nullptr);
  outlier.assign(N(), false);
}

int Frame::NumMatched() const {
  int n = 0;
  for (const auto& mp : map_points) n += mp ? 1 : 0;
  return n;
}

}  // namespace hsdslam::sparse
