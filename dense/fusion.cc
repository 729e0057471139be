#include "dense/fusion.h"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

namespace hsdslam::dense {
namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

Eigen::Vector3f ToEigen(const cv::Vec3f& v) { return {v[0], v[1], v[2]}; }

struct Merge {
  SurfelHandle handle;
  int u, v;
};

struct RowResult {
  std::vector<Merge> merges;
  std::vector<Surfel> added;
  std::vector<SurfelHandle> free_space;
  std::vector<std::pair<SurfelHandle, SurfelHandle>> redundant;
};

// Information of a surfel for the averages; an unknown one (0) counts as one measurement.
float InfoOf(const Surfel& s, float sigma) {
  return s.info > 0.0f ? s.info : s.confidence / (sigma * sigma);
}

// Folds `b` into `a` like a measurement with b's information; a keeps its creation time.
void MergeInto(Surfel& a, const Surfel& b, const io::DepthNoiseModel& noise) {
  const float c = InfoOf(a, noise.SigmaF(0.0f)), w = InfoOf(b, noise.SigmaF(0.0f)), sum = c + w;
  if (!(sum > 0.0f)) return;
  a.position = (c * a.position + w * b.position) / sum;
  const Eigen::Vector3f n = c * a.normal + w * b.normal;
  if (n.norm() > 1e-6f) a.normal = n.normalized();
  a.radius = (c * a.radius + w * b.radius) / sum;
  for (int k = 0; k < 3; ++k) {
    a.color[k] = static_cast<uint8_t>(
        std::clamp((c * a.color[k] + w * b.color[k]) / sum + 0.5f, 0.0f, 255.0f));
  }
  a.info = sum;
  a.confidence += b.confidence;
  a.t = std::max(a.t, b.t);
  a.t0 = std::min(a.t0, b.t0);
}

// The gate of a surfel against a measurement of standard deviation sigma: gate_sigmas standard
// deviations of their difference, at least `floor`.
float Gate(const Surfel& s, float sigma, float floor, const FusionOptions& o) {
  const float var_s = s.info > 0.0f ? 1.0f / s.info : sigma * sigma;
  return std::max(floor, o.gate_sigmas * std::sqrt(var_s + sigma * sigma));
}

}  // namespace

void PreprocessOptions::Check() const {
  if (!(min_depth > 0.0f) || !(max_depth > min_depth) || !std::isfinite(max_depth)) {
    throw std::invalid_argument("PreprocessOptions: need 0 < min_depth < max_depth (finite), got " +
                                std::to_string(min_depth) + ".." + std::to_string(max_depth));
  }
  if (bilateral_radius < 0 || bilateral_radius > 10) {
    throw std::invalid_argument("PreprocessOptions: bilateral_radius must be in 0..10");
  }
  if (!(bilateral_sigma_space_px > 0.0f) || !(bilateral_sigma_range_m > 0.0f)) {
    throw std::invalid_argument("PreprocessOptions: bilateral sigmas must be positive");
  }
}

void FusionOptions::Check() const {
  noise.Check();
  if (!(association_dist_m > 0.0f)) {
    throw std::invalid_argument("FusionOptions: association_dist_m must be positive");
  }
  if (!(gate_sigmas > 0.0f)) {
    throw std::invalid_argument("FusionOptions: gate_sigmas must be positive");
  }
  if (!(association_angle_rad > 0.0f) || association_angle_rad > 3.1416f) {
    throw std::invalid_argument("FusionOptions: association_angle_rad must be in (0, pi]");
  }
  if (!(confidence_sigma > 0.0f) || radial_normaliser_px < 0.0f) {
    throw std::invalid_argument("FusionOptions: confidence_sigma > 0, radial_normaliser_px >= 0");
  }
  if (new_surfel_stride < 1 || new_surfel_stride > 8) {
    throw std::invalid_argument("FusionOptions: new_surfel_stride must be in 1..8");
  }
  if (unstable_timeout < 1) {
    throw std::invalid_argument("FusionOptions: unstable_timeout must be >= 1 frame");
  }
  if (!(free_space_margin_m > 0.0f)) {
    throw std::invalid_argument("FusionOptions: free_space_margin_m must be positive");
  }
  if (!(redundant_dist_factor >= 0.0f && redundant_dist_factor <= 2.0f) ||
      !(redundant_angle_rad > 0.0f && redundant_angle_rad < 1.5708f)) {
    throw std::invalid_argument(
        "FusionOptions: redundant_dist_factor in [0, 2], redundant_angle_rad in (0, pi/2)");
  }
}

void ComputeVertexMap(const cv::Mat& depth, const geometry::PinholeCamera& camera,
                      cv::Mat* vertex) {
  const int W = depth.cols, H = depth.rows;
  const float fx = static_cast<float>(camera.fx()), fy = static_cast<float>(camera.fy());
  const float cx = static_cast<float>(camera.cx()), cy = static_cast<float>(camera.cy());
  vertex->create(H, W, CV_32FC3);
  tbb::parallel_for(0, H, [&](int v) {
    const float* d = depth.ptr<float>(v);
    cv::Vec3f* out = vertex->ptr<cv::Vec3f>(v);
    const float ry = (static_cast<float>(v) - cy) / fy;
    for (int u = 0; u < W; ++u) {
      const float z = d[u];
      out[u] = z > 0.0f ? cv::Vec3f((static_cast<float>(u) - cx) * z / fx, ry * z, z)
                        : cv::Vec3f(kNaN, kNaN, kNaN);
    }
  });
}

void ComputeVertexNormalMaps(const cv::Mat& depth, const geometry::PinholeCamera& camera,
                             cv::Mat* vertex, cv::Mat* normal) {
  const int W = depth.cols, H = depth.rows;
  ComputeVertexMap(depth, camera, vertex);
  normal->create(H, W, CV_32FC3);
  const cv::Vec3f nan3(kNaN, kNaN, kNaN);
  tbb::parallel_for(0, H, [&](int v) {
    cv::Vec3f* out = normal->ptr<cv::Vec3f>(v);
    if (v == 0 || v == H - 1) {
      for (int u = 0; u < W; ++u) out[u] = nan3;
      return;
    }
    const cv::Vec3f* above = vertex->ptr<cv::Vec3f>(v - 1);
    const cv::Vec3f* row = vertex->ptr<cv::Vec3f>(v);
    const cv::Vec3f* below = vertex->ptr<cv::Vec3f>(v + 1);
    out[0] = nan3;
    out[W - 1] = nan3;
    for (int u = 1; u < W - 1; ++u) {
      out[u] = nan3;
      const cv::Vec3f& c = row[u];
      const cv::Vec3f& l = row[u - 1];
      const cv::Vec3f& r = row[u + 1];
      const cv::Vec3f& t = above[u];
      const cv::Vec3f& b = below[u];
      if (std::isnan(c[2]) || std::isnan(l[2]) || std::isnan(r[2]) || std::isnan(t[2]) ||
          std::isnan(b[2])) {
        continue;
      }
      const float ax = r[0] - l[0], ay = r[1] - l[1], az = r[2] - l[2];
      const float bx = b[0] - t[0], by = b[1] - t[1], bz = b[2] - t[2];
      float nx = ay * bz - az * by, ny = az * bx - ax * bz, nz = ax * by - ay * bx;
      const float len = std::sqrt(nx * nx + ny * ny + nz * nz);
      if (!(len > 0.0f)) continue;
      // Face the camera.
      const float s = (nx * c[0] + ny * c[1] + nz * c[2] > 0.0f ? -1.0f : 1.0f) / len;
      nx *= s;
      ny *= s;
      nz *= s;
      out[u] = cv::Vec3f(nx, ny, nz);
    }
  });
}

InputFrame Preprocess(const cv::Mat& image, const cv::Mat& depth,
                      const geometry::PinholeCamera& camera, const PreprocessOptions& options) {
  options.Check();
  const int W = camera.width(), H = camera.height();
  if (depth.empty() || depth.type() != CV_32FC1 || depth.cols != W || depth.rows != H) {
    throw std::invalid_argument("dense::Preprocess: depth must be CV_32FC1 " + std::to_string(W) +
                                "x" + std::to_string(H));
  }
  if (image.empty() || image.cols != W || image.rows != H ||
      (image.type() != CV_8UC3 && image.type() != CV_8UC1)) {
    throw std::invalid_argument("dense::Preprocess: image must be CV_8UC3 or CV_8UC1 " +
                                std::to_string(W) + "x" + std::to_string(H));
  }
  InputFrame f;
  f.depth = depth.clone();
  for (int v = 0; v < H; ++v) {
    float* d = f.depth.ptr<float>(v);
    for (int u = 0; u < W; ++u) {
      if (!std::isfinite(d[u]) || d[u] < options.min_depth || d[u] > options.max_depth) d[u] = 0;
    }
  }
  if (options.bilateral_radius > 0) {
    cv::bilateralFilter(f.depth, f.depth_filtered, 2 * options.bilateral_radius + 1,
                        options.bilateral_sigma_range_m, options.bilateral_sigma_space_px);
    f.depth_filtered.setTo(0, f.depth == 0);  // holes stay holes
  } else {
    f.depth_filtered = f.depth.clone();
  }
  ComputeVertexMap(f.depth, camera, &f.vertex);
  ComputeVertexNormalMaps(f.depth_filtered, camera, &f.vertex_filtered, &f.normal);
  if (image.type() == CV_8UC3) {
    f.color = image;
    cv::Mat gray;
    cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
    gray.convertTo(f.intensity, CV_32F, 1.0 / 255.0);
  } else {
    cv::cvtColor(image, f.color, cv::COLOR_GRAY2BGR);
    image.convertTo(f.intensity, CV_32F, 1.0 / 255.0);
  }
  for (int v = 0; v < H; ++v) {
    const cv::Vec3f* n = f.normal.ptr<cv::Vec3f>(v);
    for (int u = 0; u < W; ++u) f.valid_pixels += !std::isnan(n[u][2]);
  }
  return f;
}

float SurfelRadius(float depth, float normal_z, float focal) {
  const float base = std::sqrt(2.0f) * depth / focal;
  const float nz = std::abs(normal_z);
  return nz > 0.5f ? base / nz : 2.0f * base;
}

float MeasurementConfidence(float u, float v, const geometry::PinholeCamera& camera,
                            const FusionOptions& options) {
  const float norm = options.radial_normaliser_px > 0.0f
                         ? options.radial_normaliser_px
                         : 0.5f * std::hypot(static_cast<float>(camera.width()),
                                             static_cast<float>(camera.height()));
  const float gamma =
      std::hypot(u - static_cast<float>(camera.cx()), v - static_cast<float>(camera.cy())) / norm;
  return std::exp(-gamma * gamma / (2.0f * options.confidence_sigma * options.confidence_sigma));
}

FusionStats Fuse(SurfelMap& map, const InputFrame& frame, const ModelPrediction& index_map,
                 const geometry::PinholeCamera& camera, const geometry::SE3& T_world_cam, int now,
                 const FusionOptions& options) {
  options.Check();
  const int W = camera.width(), H = camera.height();
  if (index_map.width != W || index_map.height != H || frame.depth.cols != W ||
      frame.depth.rows != H) {
    throw std::invalid_argument("dense::Fuse: frame, index map and camera sizes differ");
  }
  const Eigen::Matrix3f R_wc = T_world_cam.RotationMatrix().cast<float>();
  const Eigen::Vector3f t_wc = T_world_cam.Translation().cast<float>();
  const Eigen::Matrix3f R_cw = R_wc.transpose();
  const Eigen::Vector3f t_cw = -(R_cw * t_wc);
  const float fx = static_cast<float>(camera.fx()), fy = static_cast<float>(camera.fy());
  const float cx = static_cast<float>(camera.cx()), cy = static_cast<float>(camera.cy());
  const float focal = 0.5f * (fx + fy);
  const float cos_gate = std::cos(options.association_angle_rad);
  const int stride = options.new_surfel_stride;
  const int phase = now % stride;

  // Phase A (read-only, parallel over rows): decide merges, new surfels and free-space victims.
  std::vector<RowResult> rows(H);
  tbb::parallel_for(0, H, [&](int v) {
    RowResult& rr = rows[v];
    const float ray_y = (v - cy) / fy;
    for (int u = 0; u < W; ++u) {
      const cv::Vec3f& nm = frame.normal.at<cv::Vec3f>(v, u);
      const float d = frame.depth.at<float>(v, u);
      const bool measured = d > 0.0f && !std::isnan(nm[2]);
      const float ray_x = (u - cx) / fx;
      const float ray_len = std::sqrt(1.0f + ray_x * ray_x + ray_y * ray_y);
      const float sigma = options.noise.SigmaF(d);
      const SurfelHandle h = index_map.IndexAt(u, v);
      if (h != kNoSurfel && measured) {
        // A surfel merges with the one pixel its centre projects into (half-open cells: never
        // two pixels, so the parallel merge below touches each surfel once). The distance is
        // taken along this pixel's ray to the surfel's disc.
        const Surfel& s = map.Get(h);
        const Eigen::Vector3f p = R_cw * s.position + t_cw;
        const float xc = fx * p.x() / p.z() + cx, yc = fy * p.y() / p.z() + cy;
        const float fu = static_cast<float>(u), fv = static_cast<float>(v);
        const float z_disc = index_map.vertex.at<cv::Vec3f>(v, u)[2];
        if (p.z() > 0.0f && xc >= fu - 0.5f && xc < fu + 0.5f && yc >= fv - 0.5f &&
            yc < fv + 0.5f &&
            std::abs(z_disc - d) * ray_len < Gate(s, sigma, options.association_dist_m, options) &&
            (R_cw * s.normal).dot(ToEigen(nm)) > cos_gate) {
          rr.merges.push_back({h, u, v});
        }
      }
      if (!measured || u % stride != phase || v % stride != phase) continue;
      bool add = true;
      if (h != kNoSurfel) {
        const Surfel& s = map.Get(h);
        const float z_model = index_map.vertex.at<cv::Vec3f>(v, u)[2];
        const float diff = (d - z_model) * ray_len;
        if (std::abs(diff) < Gate(s, sigma, options.association_dist_m, options)) {
          add = false;  // the surface is already modelled here
        } else if (diff > Gate(s, sigma, options.free_space_margin_m, options) &&
                   !map.IsStable(s)) {
          rr.free_space.push_back(h);  // seen through: the surfel lies in free space
        }
      }
      if (!add) continue;
      Surfel s;
      s.position = R_wc * ToEigen(frame.vertex.at<cv::Vec3f>(v, u)) + t_wc;
      s.normal = (R_wc * ToEigen(nm)).normalized();
      s.radius = SurfelRadius(frame.depth_filtered.at<float>(v, u), nm[2], focal);
      s.confidence =
          MeasurementConfidence(static_cast<float>(u), static_cast<float>(v), camera, options);
      s.info = s.confidence / (sigma * sigma);
      const cv::Vec3b& bgr = frame.color.at<cv::Vec3b>(v, u);
      s.color = {bgr[2], bgr[1], bgr[0]};
      s.t = s.t0 = now;
      rr.added.push_back(s);
    }
  });

  // Phase B: apply merges (distinct surfels, so parallel is race-free), then index upkeep.
  std::vector<Merge> merges;
  for (const RowResult& rr : rows) merges.insert(merges.end(), rr.merges.begin(), rr.merges.end());
  tbb::parallel_for(size_t{0}, merges.size(), [&](size_t i) {
    const Merge& m = merges[i];
    Surfel& s = map.Mutable(m.handle);
    const cv::Vec3f& nm = frame.normal.at<cv::Vec3f>(m.v, m.u);
    const float alpha =
        MeasurementConfidence(static_cast<float>(m.u), static_cast<float>(m.v), camera, options);
    const float r_new = SurfelRadius(frame.depth_filtered.at<float>(m.v, m.u), nm[2], focal);
    const float d = frame.depth.at<float>(m.v, m.u);
    const float sigma = options.noise.SigmaF(d);
    const float w_new = alpha / (sigma * sigma);  // inverse-variance weight of the measurement
    const float w_old = InfoOf(s, sigma);
    if (r_new < 1.5f * s.radius) {
      const float wsum = w_old + w_new;
      const Eigen::Vector3f p_new = R_wc * ToEigen(frame.vertex.at<cv::Vec3f>(m.v, m.u)) + t_wc;
      const Eigen::Vector3f n_new = R_wc * ToEigen(nm);
      s.position = (w_old * s.position + w_new * p_new) / wsum;
      const Eigen::Vector3f n = w_old * s.normal + w_new * n_new;
      if (n.norm() > 1e-6f) s.normal = n.normalized();
      s.radius = (w_old * s.radius + w_new * r_new) / wsum;
      const cv::Vec3b& bgr = frame.color.at<cv::Vec3b>(m.v, m.u);
      for (int k = 0; k < 3; ++k) {
        s.color[k] = static_cast<uint8_t>(
            std::clamp((w_old * s.color[k] + w_new * bgr[2 - k]) / wsum + 0.5f, 0.0f, 255.0f));
      }
    }
    s.info = w_old + w_new;
    s.confidence += alpha;
    s.t = now;
  });
  for (const Merge& m : merges) map.NoteUpdated(m.handle);

  FusionStats stats;
  stats.merged = merges.size();

  // Redundant twins among the winners of neighbouring index-map pixels (after this frame's
  // updates). Pairs are found in parallel per row and resolved in row order, each surfel taking
  // part in at most one merge per frame: deterministic.
  std::vector<SurfelHandle> redundant_victims, redundant_keepers;
  if (options.redundant_dist_factor > 0.0f) {
    const float cos_redundant = std::cos(options.redundant_angle_rad);
    const float f2 = options.redundant_dist_factor * options.redundant_dist_factor;
    tbb::parallel_for(0, H, [&](int v) {
      RowResult& rr = rows[v];
      for (int u = 0; u < W; ++u) {
        const SurfelHandle a = index_map.IndexAt(u, v);
        if (a == kNoSurfel) continue;
        const Surfel& sa = map.Get(a);
        for (const auto& [du, dv] : {std::pair{1, 0}, std::pair{0, 1}}) {
          if (u + du >= W || v + dv >= H) continue;
          const SurfelHandle b = index_map.IndexAt(u + du, v + dv);
          if (b == kNoSurfel || b == a) continue;
          const Surfel& sb = map.Get(b);
          const float r = std::min(sa.radius, sb.radius);
          if ((sa.position - sb.position).squaredNorm() < f2 * r * r &&
              sa.normal.dot(sb.normal) > cos_redundant) {
            rr.redundant.emplace_back(a, b);
          }
        }
      }
    });
    std::vector<SurfelHandle> touched;
    for (const RowResult& rr : rows) {
      for (const auto& [a, b] : rr.redundant) {
        touched.push_back(a);
        touched.push_back(b);
      }
    }
    std::sort(touched.begin(), touched.end());
    std::vector<uint8_t> used(touched.size(), 0);
    auto slot = [&](SurfelHandle h) {
      return static_cast<size_t>(std::lower_bound(touched.begin(), touched.end(), h) -
                                 touched.begin());
    };
    for (const RowResult& rr : rows) {
      for (const auto& [a, b] : rr.redundant) {
        const size_t ia = slot(a), ib = slot(b);
        if (used[ia] || used[ib]) continue;
        used[ia] = used[ib] = 1;
        // The more confident one (then the older, then the lower handle) absorbs the other.
        const Surfel& sa = map.Get(a);
        const Surfel& sb = map.Get(b);
        const bool keep_a = sa.confidence != sb.confidence ? sa.confidence > sb.confidence
                            : sa.t0 != sb.t0               ? sa.t0 < sb.t0
                                                           : a < b;
        const SurfelHandle keep = keep_a ? a : b, drop = keep_a ? b : a;
        MergeInto(map.Mutable(keep), map.Get(drop), options.noise);
        map.NoteUpdated(keep);
        redundant_victims.push_back(drop);
        redundant_keepers.push_back(keep);
      }
    }
  }
  stats.merged_redundant = redundant_victims.size();
  std::vector<SurfelHandle> free_space;
  for (const RowResult& rr : rows) {
    free_space.insert(free_space.end(), rr.free_space.begin(), rr.free_space.end());
  }
  std::sort(free_space.begin(), free_space.end());
  free_space.erase(std::unique(free_space.begin(), free_space.end()), free_space.end());
  // Merged surfels were confirmed this frame; a single see-through pixel must not remove them.
  // So were the surfels that absorbed a redundant twin.
  std::vector<SurfelHandle> merged_handles = std::move(redundant_keepers);
  for (const Merge& m : merges) merged_handles.push_back(m.handle);
  std::sort(merged_handles.begin(), merged_handles.end());
  merged_handles.erase(std::unique(merged_handles.begin(), merged_handles.end()),
                       merged_handles.end());
  std::vector<SurfelHandle> victims;
  std::set_difference(free_space.begin(), free_space.end(), merged_handles.begin(),
                      merged_handles.end(), std::back_inserter(victims));
  stats.removed_free_space = victims.size();
  victims.insert(victims.end(), redundant_victims.begin(), redundant_victims.end());
  map.Remove(std::move(victims));
  for (const RowResult& rr : rows) {
    for (const Surfel& s : rr.added) map.Add(s);
    stats.added += rr.added.size();
  }
  stats.removed_timeout = map.RemoveTimedOutUnstable(now, options.unstable_timeout);
  return stats;
}

}  // namespace hsdslam::dense
