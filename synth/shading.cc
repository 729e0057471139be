#include "synth/shading.h"

#include <algorithm>
#include <cmath>

#include "synth/random.h"

namespace hsdslam::synth {

namespace {

using Vec3f = Eigen::Vector3f;

constexpr float kMinFilter = 1e-5f;

// Blend weight of per-cell detail: fades out once a pixel covers a good part of a cell.
float Detail(float fw, float cell) { return std::clamp(1.5f - 1.5f * fw / cell, 0.0f, 1.0f); }

Vec3f Mix(const Vec3f& a, const Vec3f& b, float t) { return a + (b - a) * t; }

uint64_t CellKey(uint64_t seed, float x, float cell, float y, float cell_y) {
  return HashCombine(seed, static_cast<uint64_t>(static_cast<int64_t>(std::floor(x / cell))),
                     static_cast<uint64_t>(static_cast<int64_t>(std::floor(y / cell_y))));
}

// Footprint of one pixel along the in-plane unit axis `a`: stretched by 1/cos along the
// direction in which the ray grazes the surface.
float Footprint(const SurfaceHit& h, const Vec3f& a) {
  const float cos_t = std::max(std::abs(h.n.dot(h.dir)), 0.05f);
  Vec3f tangential = h.dir - h.n * h.n.dot(h.dir);
  const float tn = tangential.norm();
  if (tn < 1e-6f) return std::max(h.pixel_size, kMinFilter);
  tangential /= tn;
  const float along = a.dot(tangential);
  return std::max(kMinFilter, h.pixel_size * std::sqrt(along * along / (cos_t * cos_t) +
                                                        std::max(0.0f, 1.0f - along * along)));
}

Vec3f RoadAlbedo(const Material& m, const TownOptions& town, const SurfaceHit& h) {
  const float P = static_cast<float>(town.block_period_m);
  const float half = static_cast<float>(town.road_width_m) / 2;
  const float edge = static_cast<float>(town.lane_marking_offset_m);
  const float fx = Footprint(h, Vec3f::UnitX()), fy = Footprint(h, Vec3f::UnitY());
  const float x = h.p.x(), y = h.p.y();
  const float dx = x - std::round(x / P) * P, dy = y - std::round(y / P) * P;
  const float f = std::max(fx, fy);
  Vec3f c = m.color * (1.0f + 0.10f * ValueNoise2(x * 0.25f, y * 0.25f, m.seed) +
                       0.10f * Detail(f, 0.25f) * ValueNoise2(x * 4.0f, y * 4.0f, m.seed + 1) +
                       0.08f * Detail(f, 0.06f) * ValueNoise2(x * 16.0f, y * 16.0f, m.seed + 2));
  // Aggregate grain: 4 cm cells of random brightness on a grid turned by ~30 degrees (no
  // axis-aligned pattern), faded out once a pixel covers a cell.
  {
    const float gx = 0.866f * x - 0.5f * y, gy = 0.5f * x + 0.866f * y;
    const float grain = HashUnit(CellKey(m.seed + 4, gx, 0.04f, gy, 0.04f)) - 0.5f;
    c *= 1.0f + 0.6f * grain * Detail(std::min(fx, fy), 0.04f);
  }
  // Repaired patches of darker asphalt with sharp borders (thresholded noise, edge widened by
  // the footprint so that the border stays anti-aliased).
  const float pn = ValueNoise2(x * 0.35f, y * 0.35f, m.seed + 3);
  const float patch = std::clamp((pn - 0.45f) / (0.02f + 0.7f * f) + 0.5f, 0.0f, 1.0f);
  c *= 1.0f - 0.4f * patch;
  float paint = 0.0f;
  // Markings of a north-south street (lateral = dx) or an east-west one (lateral = dy).
  auto street = [&](float lateral, float along, float f_lat, float f_along, float cross_dist,
                    float f_cross) {
    float v = FilteredRect(lateral, -0.075f, 0.075f, f_lat) * FilteredPulse(along, 6.0f, 3.0f, f_along);
    v += FilteredRect(lateral, edge - 0.06f, edge + 0.06f, f_lat) +
         FilteredRect(lateral, -edge - 0.06f, -edge + 0.06f, f_lat);
    // Zebra crossing 1-4 m before each intersection.
    v += FilteredRect(cross_dist, 1.0f, 4.0f, f_cross) *
         FilteredPulse(lateral + 0.25f, 1.0f, 0.5f, f_lat) *
         FilteredRect(lateral, -half + 0.5f, half - 0.5f, f_lat);
    return std::min(v, 1.0f);
  };
  const bool ns = std::abs(dx) < half, ew = std::abs(dy) < half;
  if (ns && !ew) paint = street(dx, y, fx, fy, std::abs(dy) - half, fy);
  if (ew && !ns) paint = street(dy, x, fy, fx, std::abs(dx) - half, fx);
  return Mix(c, m.color2, paint * 0.9f);
}

Vec3f PavementAlbedo(const Material& m, const SurfaceHit& h) {
  if (std::abs(h.n.z()) < 0.5f) {  // kerb stones, 1 m long
    const float along = std::abs(h.n.x()) > std::abs(h.n.y()) ? h.p.y() : h.p.x();
    const float fa = Footprint(h, std::abs(h.n.x()) > std::abs(h.n.y()) ? Vec3f::UnitY() : Vec3f::UnitX());
    const float joint = FilteredPulse(along, 1.0f, 0.02f, fa);
    const float tint = (HashUnit(CellKey(m.seed, along, 1.0f, 0.0f, 1.0f)) - 0.5f) * 0.2f * Detail(fa, 1.0f);
    return Mix(m.color2 * (1.0f + tint), m.color2 * 0.5f, joint);
  }
  const float fx = Footprint(h, Vec3f::UnitX()), fy = Footprint(h, Vec3f::UnitY());
  constexpr float kSlab = 0.6f;
  const float joint = 1.0f - (1.0f - FilteredPulse(h.p.x(), kSlab, 0.02f, fx)) *
                                 (1.0f - FilteredPulse(h.p.y(), kSlab, 0.02f, fy));
  const float tint = (HashUnit(CellKey(m.seed, h.p.x(), kSlab, h.p.y(), kSlab)) - 0.5f) * 0.35f *
                     Detail(std::max(fx, fy), kSlab);
  const float gx = 0.866f * h.p.x() - 0.5f * h.p.y(), gy = 0.5f * h.p.x() + 0.866f * h.p.y();
  const float grain = (HashUnit(CellKey(m.seed + 4, gx, 0.03f, gy, 0.03f)) - 0.5f) * 0.2f *
                      Detail(std::max(fx, fy), 0.03f);
  const Vec3f slab = m.color * (1.0f + tint + grain + 0.05f * ValueNoise2(h.p.x() * 0.5f, h.p.y() * 0.5f, m.seed));
  return Mix(slab, m.color * 0.45f, joint);
}

Vec3f GlassColor(uint64_t key, float detail) {
  static const Vec3f kGlass[] = {{0.12f, 0.14f, 0.17f}, {0.35f, 0.42f, 0.50f}, {0.22f, 0.25f, 0.30f},
                                 {0.62f, 0.56f, 0.48f}, {0.65f, 0.52f, 0.30f}, {0.08f, 0.09f, 0.10f}};
  const Vec3f mean(0.27f, 0.29f, 0.32f);
  const auto idx = static_cast<size_t>(HashUnit(key) * 5.999f);
  return Mix(mean, kGlass[idx], detail);
}

Vec3f FacadeAlbedo(const Material& m, const SurfaceHit& h) {
  if (h.n.z() > 0.5f) {  // roof
    return Vec3f(0.30f, 0.29f, 0.28f) * (1.0f + 0.1f * ValueNoise2(h.p.x(), h.p.y(), m.seed));
  }
  const bool faces_x = std::abs(h.n.x()) > std::abs(h.n.y());
  const int axis = faces_x ? 1 : 0;  // horizontal wall coordinate runs along y or x
  const Vec3f u_axis = faces_x ? Vec3f::UnitY() : Vec3f::UnitX();
  const float u = h.p[axis] - m.box_min[axis];
  const float L = m.box_max[axis] - m.box_min[axis];
  const float v = h.p.z() - m.box_min.z();
  const float H = m.box_max.z() - m.box_min.z();
  const float fu = Footprint(h, u_axis), fv = Footprint(h, Vec3f::UnitZ());
  const float f = std::max(fu, fv);
  // Face id so that the per-window variation differs between the four walls.
  const float outward = faces_x ? h.n.x() : h.n.y();
  const uint64_t face = HashCombine(m.seed, static_cast<uint64_t>(axis), outward > 0 ? 1u : 0u);

  Vec3f wall;
  switch (m.pattern) {
    case WallPattern::kBrick: {
      constexpr float kRow = 0.075f, kBrick = 0.23f;
      const float row = std::floor(v / kRow);
      const float us = u + (static_cast<int64_t>(row) % 2 != 0 ? kBrick / 2 : 0.0f);
      const float mortar = 1.0f - (1.0f - FilteredPulse(v, kRow, 0.012f, fv)) *
                                      (1.0f - FilteredPulse(us, kBrick, 0.012f, fu));
      const float tint = (HashUnit(CellKey(face, us, kBrick, v, kRow)) - 0.5f) * 0.25f * Detail(f, kRow);
      wall = Mix(m.color * (1.0f + tint), m.color2, mortar);
      break;
    }
    case WallPattern::kPlaster:
      wall = m.color * (1.0f + 0.05f * ValueNoise2(u * 0.6f, v * 0.6f, m.seed) +
                        0.03f * Detail(f, 0.3f) * ValueNoise2(u * 3.0f, v * 3.0f, m.seed + 7));
      break;
    case WallPattern::kPanels: {
      const float joint = 1.0f - (1.0f - FilteredPulse(u, 1.5f, 0.03f, fu)) *
                                     (1.0f - FilteredPulse(v, m.floor_height, 0.03f, fv));
      const float tint = (HashUnit(CellKey(face, u, 1.5f, v, m.floor_height)) - 0.5f) * 0.12f *
                         Detail(f, 1.5f);
      wall = Mix(m.color * (1.0f + tint), m.color2, joint);
      break;
    }
  }
  // A darker plinth at the foot of the wall, and a cornice band under the roof edge.
  wall = Mix(wall, wall * 0.7f, FilteredRect(v, -1.0f, 0.45f, fv));
  // Cornice band under the roof edge.
  wall = Mix(wall, wall * 0.75f, FilteredRect(v, H - 0.35f, H + 1.0f, fv));

  const bool front_or_back = (axis == 0) == (m.front_axis == 0);
  if (!front_or_back && m.blank_sides) return wall;

  const float fh = m.floor_height, ww = m.window_width, wh = m.window_height, cs = m.column_spacing;
  const int cols = static_cast<int>(std::floor((L - 0.8f) / cs));
  if (cols <= 0) return wall;
  const float margin = (L - static_cast<float>(cols) * cs) / 2;
  const int floors = static_cast<int>(std::floor((H - 0.6f - 0.9f - wh) / fh)) + 1;
  const float top = static_cast<float>(floors - 1) * fh + 0.9f + wh + 0.1f;
  const float col_phase = u - margin - (cs - ww) / 2;
  const float in_cols = FilteredRect(u, margin, L - margin, fu);
  const float upper = FilteredRect(v, fh, top, fv);
  constexpr float kFrame = 0.07f;
  const float glass = FilteredPulse(col_phase, cs, ww, fu) * FilteredPulse(v - 0.9f, fh, wh, fv);
  const float frame = FilteredPulse(col_phase + kFrame, cs, ww + 2 * kFrame, fu) *
                      FilteredPulse(v - 0.9f + kFrame, fh, wh + 2 * kFrame, fv);
  const float detail = Detail(f, 0.5f * ww);
  const uint64_t win_key = CellKey(face, col_phase, cs, v - 0.9f, fh);
  Vec3f glass_c = GlassColor(win_key, detail);
  // A mullion splits each window in two.
  glass_c = Mix(glass_c, m.color2, FilteredPulse(col_phase - ww / 2 + 0.03f, cs, 0.06f, fu));
  Vec3f c = wall;
  const float wu = in_cols * upper;
  c = Mix(c, m.color2, wu * std::max(0.0f, frame - glass));
  c = Mix(c, glass_c, wu * glass);

  if (!front_or_back) return c;
  // Ground floor: shop windows under a sign band, or a door and plain windows.
  const float ground = FilteredRect(v, -1.0f, fh, fv);
  if (ground <= 0.0f) return c;
  if (m.shop_front) {
    const float shop = FilteredPulse(u - margin - 0.3f, cs, cs - 0.6f, fu) * FilteredRect(v, 0.35f, 2.5f, fv) * in_cols;
    const Vec3f display = GlassColor(HashCombine(win_key, 99), detail) * 1.2f;
    c = Mix(c, display, shop);
    const float band = FilteredRect(v, fh - 0.7f, fh - 0.1f, fv) * FilteredRect(u, margin, L - margin, fu);
    static const Vec3f kSign[] = {{0.70f, 0.10f, 0.10f}, {0.10f, 0.45f, 0.20f}, {0.10f, 0.20f, 0.60f},
                                  {0.85f, 0.70f, 0.10f}, {0.92f, 0.92f, 0.90f}, {0.15f, 0.15f, 0.15f}};
    const auto si = static_cast<size_t>(HashUnit(HashCombine(m.seed, 5)) * 5.999f);
    const Vec3f sign_c = kSign[si];
    const Vec3f letter_c = si >= 3 ? Vec3f(0.08f, 0.08f, 0.10f) : Vec3f(0.95f, 0.95f, 0.92f);
    // Letters: blocks on a 0.09 x 0.1 m grid inside 0.3 m cells with gaps between them.
    const float lv = v - (fh - 0.6f);
    const float in_line = FilteredRect(lv, 0.0f, 0.4f, fv) * FilteredRect(u, margin + 0.5f, L - margin - 0.5f, fu);
    const float in_letter = FilteredPulse(u, 0.3f, 0.22f, fu);
    const float on = HashUnit(CellKey(HashCombine(m.seed, 3), u, 0.11f, lv, 0.1f)) > 0.45f ? 1.0f : 0.0f;
    const float letters = in_line * in_letter * Mix(Vec3f::Constant(0.45f), Vec3f::Constant(on), Detail(f, 0.11f))[0];
    c = Mix(c, Mix(sign_c, letter_c, letters), band);
  } else {
    const float door = FilteredRect(u, m.door_u, m.door_u + 1.1f, fu) * FilteredRect(v, -1.0f, 2.2f, fv);
    const float door_frame = FilteredRect(u, m.door_u - 0.1f, m.door_u + 1.2f, fu) *
                             FilteredRect(v, -1.0f, 2.3f, fv);
    c = Mix(c, m.color2 * 0.8f, std::max(0.0f, door_frame - door));
    c = Mix(c, Vec3f(0.28f, 0.17f, 0.10f), door);
    // Ground-floor windows like the upper ones, except beside the door.
    const float lower = FilteredRect(v, 0.0f, fh, fv) * in_cols * (1.0f - door_frame);
    c = Mix(c, m.color2, lower * std::max(0.0f, frame - glass));
    c = Mix(c, glass_c, lower * glass);
  }
  return c;
}

}  // namespace

float FilteredPulse(float x, float period, float width, float fw) {
  auto integral = [&](float y) {
    const float k = std::floor(y / period);
    return k * width + std::min(y - k * period, width);
  };
  if (fw < kMinFilter) {
    const float r = x - std::floor(x / period) * period;
    return r < width ? 1.0f : 0.0f;
  }
  if (fw > 4.0f * period) return width / period;  // the average, without float cancellation
  return std::clamp((integral(x + fw / 2) - integral(x - fw / 2)) / fw, 0.0f, 1.0f);
}

float FilteredRect(float x, float a, float b, float fw) {
  if (fw < kMinFilter) return (x >= a && x < b) ? 1.0f : 0.0f;
  const float lo = std::max(a, x - fw / 2), hi = std::min(b, x + fw / 2);
  return std::clamp((hi - lo) / fw, 0.0f, 1.0f);
}

Eigen::Vector3f Albedo(const Material& m, const TownOptions& town, const SurfaceHit& h) {
  switch (m.kind) {
    case MaterialKind::kRoad: return RoadAlbedo(m, town, h);
    case MaterialKind::kPavement: return PavementAlbedo(m, h);
    case MaterialKind::kFacade: return FacadeAlbedo(m, h);
    case MaterialKind::kCarBody: {
      // Bumper/sill band and a door seam give the boxes some structure.
      const float fz = Footprint(h, Vec3f::UnitZ());
      const float sill = FilteredRect(h.p.z(), 0.0f, 0.5f, fz);
      const float seam = FilteredPulse(h.p.x() + h.p.y(), 1.1f, 0.03f, h.pixel_size * 1.5f);
      const Vec3f body = m.color * (1.0f + 0.04f * ValueNoise3(h.p.x() * 2, h.p.y() * 2, h.p.z() * 2, m.seed));
      return Mix(Mix(body, Vec3f(0.12f, 0.12f, 0.12f), sill * 0.8f), body * 0.6f, seam * (1 - sill));
    }
    case MaterialKind::kGlass:
    case MaterialKind::kTyre:
    case MaterialKind::kMetal:
    case MaterialKind::kSignPlate:
      return m.color;
    case MaterialKind::kTrunk:
      return m.color * (1.0f + 0.25f * ValueNoise2((h.p.x() + h.p.y()) * 25.0f, h.p.z() * 4.0f, m.seed));
    case MaterialKind::kFoliage: {
      const float d = Detail(h.pixel_size, 0.12f);
      const float blotch = ValueNoise3(h.p.x() * 3, h.p.y() * 3, h.p.z() * 3, m.seed);
      const float leaves = ValueNoise3(h.p.x() * 12, h.p.y() * 12, h.p.z() * 12, m.seed + 1);
      return Mix(m.color, m.color2, 0.5f + 0.5f * blotch) * (1.0f + 0.5f * d * leaves);
    }
    case MaterialKind::kGrass: {
      const float d = Detail(h.pixel_size, 0.3f);
      return Mix(m.color, m.color2, 0.5f + 0.5f * ValueNoise2(h.p.x() * 0.2f, h.p.y() * 0.2f, m.seed)) *
             (1.0f + 0.15f * d * ValueNoise2(h.p.x() * 4, h.p.y() * 4, m.seed + 1));
    }
  }
  return m.color;
}

Eigen::Vector3f SkyColor(const Eigen::Vector3f& dir) {
  const Vec3f horizon(0.80f, 0.85f, 0.90f), zenith(0.32f, 0.50f, 0.80f);
  const float e = std::clamp(dir.z(), 0.0f, 1.0f);
  return Mix(horizon, zenith, std::sqrt(e));
}

}  // namespace hsdslam::synth
