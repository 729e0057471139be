#include "dense/prediction.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include <tbb/parallel_for.h>

namespace hsdslam::dense {
namespace {

constexpr int kBandRows = 16;
constexpr int kTile = kBandRows;    // occlusion tiles, pixels per side (a band owns its tiles)
constexpr size_t kWaveBlocks = 16;  // blocks per wave of the nearest-first splatting
constexpr float kTieBreak = 1e-3f;  // relative depth slack that counts as coplanar
constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
constexpr float kInf = std::numeric_limits<float>::infinity();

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
  ModelPrediction out;
  Predictor().Predict(map, camera, T_world_cam, now, options, &out);
  return out;
}

void Predictor::Predict(const SurfelMap& map, const geometry::PinholeCamera& camera,
                        const geometry::SE3& T_world_cam, int now, const PredictionOptions& options,
                        ModelPrediction* out_ptr) {
  options.Check();
  if (!camera.distortion().IsZero()) {
    throw std::invalid_argument("dense::Predict: the camera must be undistorted");
  }
  ModelPrediction& out = *out_ptr;
  const int W = camera.width(), H = camera.height();
  const size_t num_pixels = static_cast<size_t>(W) * H;
  out.width = W;
  out.height = H;
  // Buffers are kept when size and type match (every pixel is written below), but never one that
  // another Mat shares (a copied ModelPrediction), which would be overwritten behind its back.
  auto own = [&](cv::Mat& m, int type) {
    if (m.u != nullptr && m.u->refcount > 1) m.release();
    m.create(H, W, type);
  };
  own(out.vertex, CV_32FC3);
  own(out.normal, CV_32FC3);
  own(out.color, CV_8UC3);
  own(out.intensity, CV_32F);
  own(out.confidence, CV_32F);
  own(out.radius, CV_32F);
  own(out.t0, CV_32S);
  out.index.assign(num_pixels, kNoSurfel);
  out.blocks_visited = out.surfels_visited = out.blocks_occluded = 0;

  const geometry::SE3 T_cam_world = T_world_cam.Inverse();
  const Eigen::Matrix3f R = T_cam_world.RotationMatrix().cast<float>();
  const Eigen::Vector3f t = T_cam_world.Translation().cast<float>();
  const float fx = static_cast<float>(camera.fx()), fy = static_cast<float>(camera.fy());
  const float cx = static_cast<float>(camera.cx()), cy = static_cast<float>(camera.cy());
  const int window = map.options().time_window;
  std::vector<float>& ray_x = ray_x_;
  ray_x.resize(W);
  for (int u = 0; u < W; ++u) ray_x[u] = (static_cast<float>(u) - cx) / fx;

  // Candidate blocks, nearest first (ties by id: a fixed order).
  const std::vector<uint32_t> in_view = map.BlocksInView(camera, T_world_cam, options.min_depth,
                                                         options.max_depth, now, options.mode);
  out.blocks_visited = in_view.size();
  std::vector<BlockView>& views = views_;
  views.resize(in_view.size());
  tbb::parallel_for(size_t{0}, in_view.size(), [&](size_t i) {
    const SurfelMap::Block& b = map.block(in_view[i]);
    BlockView& bv = views[i];
    bv.block = in_view[i];
    bv.z_min = kInf;
    float x_lo = kInf, x_hi = -kInf, y_lo = kInf, y_hi = -kInf;
    for (int c = 0; c < 8; ++c) {
      const Eigen::Vector3f pw((c & 1) ? b.hi.x() : b.lo.x(), (c & 2) ? b.hi.y() : b.lo.y(),
                               (c & 4) ? b.hi.z() : b.lo.z());
      const Eigen::Vector3f p = R * pw + t;
      bv.z_min = std::min(bv.z_min, p.z());
      if (p.z() > 0.0f) {
        x_lo = std::min(x_lo, fx * p.x() / p.z() + cx);
        x_hi = std::max(x_hi, fx * p.x() / p.z() + cx);
        y_lo = std::min(y_lo, fy * p.y() / p.z() + cy);
        y_hi = std::max(y_hi, fy * p.y() / p.z() + cy);
      }
    }
    // The projection of a box is bounded by its corners' only when it is wholly in front.
    if (bv.z_min > 1e-3f) {
      bv.u0 = static_cast<int>(std::clamp(std::floor(x_lo) - 1.0f, 0.0f, W - 1.0f));
      bv.u1 = static_cast<int>(std::clamp(std::ceil(x_hi) + 1.0f, 0.0f, W - 1.0f));
      bv.v0 = static_cast<int>(std::clamp(std::floor(y_lo) - 1.0f, 0.0f, H - 1.0f));
      bv.v1 = static_cast<int>(std::clamp(std::ceil(y_hi) + 1.0f, 0.0f, H - 1.0f));
    } else {
      bv.u0 = 0, bv.u1 = W - 1, bv.v0 = 0, bv.v1 = H - 1;
    }
  });
  std::sort(views.begin(), views.end(), [](const BlockView& a, const BlockView& b) {
    return a.z_min != b.z_min ? a.z_min < b.z_min : a.block < b.block;
  });

  // Per-pixel depth key (ray depth with the tie-break) and the winner's ray depth.
  std::vector<float>& zbuf = zbuf_;
  std::vector<float>& depth = depth_;
  zbuf.assign(num_pixels, kInf);
  depth.resize(num_pixels);  // read only where a surfel won, which also writes it
  // Per tile, the farthest key of its pixels (infinite while any is empty): a block whose nearest
  // point lies behind that on every tile it covers cannot win a pixel, so it is skipped. The
  // outcome is the same as splatting everything.
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  std::vector<float>& tile_far = tile_far_;
  tile_far.assign(static_cast<size_t>(tiles_x) * tiles_y, kInf);
  std::vector<float>& tile_far_dilated = tile_far_dilated_;
  tile_far_dilated.assign(tile_far.size(), kInf);
  std::vector<uint8_t>& tile_dirty = tile_dirty_;
  tile_dirty.assign(tile_far.size(), 0);
  // True when everything at depth >= z_near inside the pixel rectangle is hidden.
  auto occluded = [&](float z_near, int u0, int u1, int v0, int v1) {
    const float z = z_near * (1.0f - 1e-5f);  // margin for rounding
    for (int ty = v0 / kTile; ty <= v1 / kTile; ++ty) {
      for (int tx = u0 / kTile; tx <= u1 / kTile; ++tx) {
        if (!(tile_far[static_cast<size_t>(ty) * tiles_x + tx] <= z)) return false;
      }
    }
    return true;
  };

  const int bands = (H + kBandRows - 1) / kBandRows;
  std::vector<std::vector<Splat>>& splats = splats_;
  std::vector<std::vector<const Splat*>>& band_splats = band_splats_;
  band_splats.resize(bands);
  std::vector<uint32_t>& wave = wave_;
  // Waves of blocks, nearest first; blocks and then single surfels are culled against the tiles
  // drawn by the waves before.
  for (size_t next = 0; next < views.size(); next += kWaveBlocks) {
    const size_t end = std::min(views.size(), next + kWaveBlocks);
    wave.clear();
    for (size_t i = next; i < end; ++i) {
      const BlockView& bv = views[i];
      if (options.occlusion_culling && occluded(bv.z_min, bv.u0, bv.u1, bv.v0, bv.v1)) {
        ++out.blocks_occluded;
        continue;
      }
      wave.push_back(views[i].block);
    }
    if (wave.empty()) continue;
    // Tile maxima over the neighbourhood that any footprint (at most max_footprint_px from its
    // centre) can reach from the centre's tile.
    const int reach = (options.max_footprint_px + kTile - 1) / kTile;
    for (int ty = 0; ty < tiles_y; ++ty) {
      for (int tx = 0; tx < tiles_x; ++tx) {
        float far = 0.0f;
        for (int y = std::max(0, ty - reach); y <= std::min(tiles_y - 1, ty + reach); ++y) {
          for (int x = std::max(0, tx - reach); x <= std::min(tiles_x - 1, tx + reach); ++x) {
            far = std::max(far, tile_far[static_cast<size_t>(y) * tiles_x + x]);
          }
        }
        tile_far_dilated[static_cast<size_t>(ty) * tiles_x + tx] = far;
      }
    }

    // Project the candidates and bound their footprints (parallel over blocks).
    // Lists are cleared, not freed: their capacity serves the next wave and the next call.
    if (splats.size() < wave.size()) splats.resize(wave.size());
    for (auto& list : splats) list.clear();
    tbb::parallel_for(size_t{0}, wave.size(), [&](size_t bi) {
      const uint32_t b = wave[bi];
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
        const float cap = static_cast<float>(options.max_footprint_px);
        const float uc = std::clamp(fx * p.x() / p.z() + cx, -1e6f, 1e6f);
        const float vc = std::clamp(fy * p.y() / p.z() + cy, -1e6f, 1e6f);
        // Quick rejection: the footprint lies within cap pixels of the centre, so within the
        // dilated neighbourhood of the centre's tile.
        if (options.occlusion_culling && uc >= 0.0f && vc >= 0.0f && uc < W && vc < H &&
            tile_far_dilated[static_cast<size_t>(static_cast<int>(vc) / kTile) * tiles_x +
                             static_cast<int>(uc) / kTile] <= (p.z() - s.radius) * (1.0f - 1e-5f)) {
          continue;
        }
        const Eigen::Vector3f n = R * s.normal;
        // Exact bounds of the disc's pixel footprint: its camera-frame box (extent r sqrt(1 -
        // n_i^2) per axis) projected, capped at max_footprint_px around the centre. Pixels are
        // sampled at their centres (integer coordinates).
        const auto extent = [&](float n_i) {
          return s.radius * std::sqrt(std::max(0.0f, 1.0f - n_i * n_i));
        };
        const float ex = extent(n.x()), ey = extent(n.y()), ez = extent(n.z());
        float u_lo = uc - cap, u_hi = uc + cap, v_lo = vc - cap, v_hi = vc + cap;
        const float z_lo = p.z() - ez, z_hi = p.z() + ez;
        if (z_lo > 0.0f) {
          const float x_lo = p.x() - ex, x_hi = p.x() + ex;
          const float y_lo = p.y() - ey, y_hi = p.y() + ey;
          u_lo = std::max(u_lo, fx * x_lo / (x_lo >= 0.0f ? z_hi : z_lo) + cx);
          u_hi = std::min(u_hi, fx * x_hi / (x_hi >= 0.0f ? z_lo : z_hi) + cx);
          v_lo = std::max(v_lo, fy * y_lo / (y_lo >= 0.0f ? z_hi : z_lo) + cy);
          v_hi = std::min(v_hi, fy * y_hi / (y_hi >= 0.0f ? z_lo : z_hi) + cy);
        }
        // Keeps the integer conversions defined for any position (a rim near the camera plane).
        u_lo = std::clamp(u_lo, -2e6f, 2e6f), u_hi = std::clamp(u_hi, -2e6f, 2e6f);
        v_lo = std::clamp(v_lo, -2e6f, 2e6f), v_hi = std::clamp(v_hi, -2e6f, 2e6f);
        const int u0 = std::max(0, static_cast<int>(std::ceil(u_lo)));
        const int u1 = std::min(W - 1, static_cast<int>(std::floor(u_hi)));
        const int v0 = std::max(0, static_cast<int>(std::ceil(v_lo)));
        const int v1 = std::min(H - 1, static_cast<int>(std::floor(v_hi)));
        if (u0 > u1 || v0 > v1) continue;
        // The disc is within r of p, so nothing of it is nearer than p.z - r.
        if (options.occlusion_culling && occluded(p.z() - s.radius, u0, u1, v0, v1)) continue;
        mine.push_back({MakeHandle(b, slot), p, n, s.radius * s.radius, u0, u1, v0, v1});
      }
    });
    for (auto& list : band_splats) list.clear();
    for (size_t bi = 0; bi < wave.size(); ++bi) {
      const auto& list = splats[bi];
      out.surfels_visited += list.size();
      for (const Splat& sp : list) {
        for (int band = sp.v0 / kBandRows; band <= sp.v1 / kBandRows; ++band) {
          band_splats[band].push_back(&sp);
        }
      }
    }

    // Z-buffered disc rasterisation, parallel over bands of rows. Each band owns its rows and
    // visits splats in a fixed order, so the result does not depend on scheduling.
    tbb::parallel_for(0, bands, [&](int band) {
      const int r0 = band * kBandRows, r1 = std::min(H, r0 + kBandRows) - 1;
      uint8_t* dirty = tile_dirty.data() + static_cast<size_t>(band) * tiles_x;
      for (const Splat* sp_ptr : band_splats[band]) {
        const Splat& sp = *sp_ptr;
        const float np = sp.n.dot(sp.p);
        const float inv_r2 = 1.0f / sp.r2;
        for (int v = std::max(sp.v0, r0); v <= std::min(sp.v1, r1); ++v) {
          const size_t row = static_cast<size_t>(v) * W;
          float* z_row = zbuf.data() + row;
          const float dy = (static_cast<float>(v) - cy) / fy;
          const float nd_row = sp.n.y() * dy + sp.n.z();
          const float oy0 = -sp.p.y(), oz0 = -sp.p.z();
          for (int u = sp.u0; u <= sp.u1; ++u) {
            const float dx = ray_x[u];
            const float nd = sp.n.x() * dx + nd_row;
            if (std::abs(nd) < 1e-6f) continue;
            const float lambda = np / nd;  // depth of the ray-plane intersection
            if (!(lambda > 0.0f)) continue;
            const float ox = lambda * dx - sp.p.x(), oy = lambda * dy + oy0, oz = lambda + oz0;
            const float off2 = ox * ox + oy * oy + oz * oz;
            if (off2 > sp.r2) continue;
            // Among (nearly) coplanar discs the one centred nearest the ray wins: each surfel
            // then owns the pixels around its centre, which fusion relies on.
            const float key = lambda * (1.0f + kTieBreak * off2 * inv_r2);
            if (key >= z_row[u]) continue;
            z_row[u] = key;
            depth[row + u] = lambda;
            out.index[row + u] = sp.handle;
            dirty[u / kTile] = 1;
          }
        }
      }
      // Tile maxima of this band's changed tiles, for the culling of the next waves.
      for (int tx = 0; tx < tiles_x; ++tx) {
        if (!dirty[tx]) continue;
        dirty[tx] = 0;
        float far = 0.0f;
        for (int v = r0; v <= r1 && far < kInf; ++v) {
          const float* z_row = zbuf.data() + static_cast<size_t>(v) * W;
          for (int u = tx * kTile; u < std::min(W, (tx + 1) * kTile); ++u) {
            float key = z_row[u];
            // A pinhole between two drawn pixels of a row (discs that just fail to overlap)
            // counts as closed at its neighbours' depth: the surface is not seen through it.
            if (key == kInf && u > 0 && u + 1 < W && z_row[u - 1] < kInf && z_row[u + 1] < kInf) {
              key = std::max(z_row[u - 1], z_row[u + 1]);
            }
            far = std::max(far, key);
          }
        }
        tile_far[static_cast<size_t>(band) * tiles_x + tx] = far;
      }
    });
  }

  // Attributes once per pixel, from the winning surfel.
  const cv::Vec3f nan3(kNaN, kNaN, kNaN);
  tbb::parallel_for(0, H, [&](int v) {
    const float dy = (static_cast<float>(v) - cy) / fy;
    cv::Vec3f* vertex = out.vertex.ptr<cv::Vec3f>(v);
    cv::Vec3f* normal = out.normal.ptr<cv::Vec3f>(v);
    cv::Vec3b* color = out.color.ptr<cv::Vec3b>(v);
    float* intensity = out.intensity.ptr<float>(v);
    float* confidence = out.confidence.ptr<float>(v);
    float* radius = out.radius.ptr<float>(v);
    int32_t* t0 = out.t0.ptr<int32_t>(v);
    const size_t row = static_cast<size_t>(v) * W;
    for (int u = 0; u < W; ++u) {
      const SurfelHandle h = out.index[row + u];
      if (h == kNoSurfel) {
        vertex[u] = nan3;
        normal[u] = nan3;
        color[u] = cv::Vec3b(0, 0, 0);
        intensity[u] = kNaN;
        confidence[u] = 0.0f;
        radius[u] = 0.0f;
        t0[u] = -1;
        continue;
      }
      const Surfel& s = map.Get(h);
      const float lambda = depth[row + u];
      vertex[u] = cv::Vec3f(lambda * ray_x[u], lambda * dy, lambda);
      const Eigen::Vector3f n = R * s.normal;
      normal[u] = cv::Vec3f(n.x(), n.y(), n.z());
      color[u] = cv::Vec3b(s.color[2], s.color[1], s.color[0]);
      intensity[u] = (0.299f * s.color[0] + 0.587f * s.color[1] + 0.114f * s.color[2]) / 255.0f;
      confidence[u] = s.confidence;
      radius[u] = s.radius;
      t0[u] = s.t0;
    }
  });
}

}  // namespace hsdslam::dense
