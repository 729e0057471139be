#include "synth/town.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <stdexcept>
#include <string>

#include "synth/random.h"

namespace hsdslam::synth {

namespace {

using Vec3f = Eigen::Vector3f;

class TownBuilder {
 public:
  explicit TownBuilder(Town* town) : town_(town) {}

  uint32_t AddMaterial(const Material& m) {
    town_->materials.push_back(m);
    return static_cast<uint32_t>(town_->materials.size() - 1);
  }

  // Shared materials collect all their boxes in one mesh.
  Mesh& MeshFor(uint32_t material) {
    auto it = mesh_of_material_.find(material);
    if (it == mesh_of_material_.end()) {
      town_->meshes.push_back(Mesh{{}, {}, material});
      it = mesh_of_material_.emplace(material, town_->meshes.size() - 1).first;
    }
    return town_->meshes[it->second];
  }

  // An axis-aligned box; the bottom face is left out for boxes standing on something.
  void AddBox(uint32_t material, const Vec3f& lo, const Vec3f& hi, bool bottom = false) {
    AddOrientedBox(material, (lo + hi) / 2, (hi - lo) / 2, 0.0f, bottom);
  }

  // A box of half extents `half` rotated by `yaw` about z around `center`.
  void AddOrientedBox(uint32_t material, const Vec3f& center, const Vec3f& half, float yaw,
                      bool bottom = false) {
    Mesh& mesh = MeshFor(material);
    const auto base = static_cast<uint32_t>(mesh.vertices.size());
    const float c = std::cos(yaw), s = std::sin(yaw);
    for (int k = 0; k < 8; ++k) {
      const Vec3f local((k & 1 ? 1.f : -1.f) * half.x(), (k & 2 ? 1.f : -1.f) * half.y(),
                        (k & 4 ? 1.f : -1.f) * half.z());
      mesh.vertices.emplace_back(center.x() + c * local.x() - s * local.y(),
                                 center.y() + s * local.x() + c * local.y(), center.z() + local.z());
    }
    // Faces as quads of corner indices, counter-clockwise seen from outside.
    static constexpr uint32_t kQuads[6][4] = {{0, 2, 3, 1}, {4, 5, 7, 6}, {0, 1, 5, 4},
                                              {2, 6, 7, 3}, {0, 4, 6, 2}, {1, 3, 7, 5}};
    for (int f = bottom ? 0 : 1; f < 6; ++f) {
      const auto& q = kQuads[f];
      mesh.triangles.push_back({base + q[0], base + q[1], base + q[2]});
      mesh.triangles.push_back({base + q[0], base + q[2], base + q[3]});
    }
  }

  void AddQuad(uint32_t material, const Vec3f& a, const Vec3f& b, const Vec3f& c, const Vec3f& d) {
    Mesh& mesh = MeshFor(material);
    const auto base = static_cast<uint32_t>(mesh.vertices.size());
    mesh.vertices.insert(mesh.vertices.end(), {a, b, c, d});
    mesh.triangles.push_back({base, base + 1, base + 2});
    mesh.triangles.push_back({base, base + 2, base + 3});
  }

  // A lumpy ellipsoid (a subdivided octahedron with jittered radii) for tree crowns.
  void AddBlob(uint32_t material, const Vec3f& center, float radius, float squash, uint64_t seed) {
    std::vector<Vec3f> verts = {{1, 0, 0}, {-1, 0, 0}, {0, 1, 0}, {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
    std::vector<std::array<uint32_t, 3>> tris = {{0, 2, 4}, {2, 1, 4}, {1, 3, 4}, {3, 0, 4},
                                                 {2, 0, 5}, {1, 2, 5}, {3, 1, 5}, {0, 3, 5}};
    for (int level = 0; level < 2; ++level) {
      std::map<std::pair<uint32_t, uint32_t>, uint32_t> mid;
      auto midpoint = [&](uint32_t a, uint32_t b) {
        const auto key = std::minmax(a, b);
        auto it = mid.find(key);
        if (it != mid.end()) return it->second;
        verts.push_back((verts[a] + verts[b]).normalized());
        const auto idx = static_cast<uint32_t>(verts.size() - 1);
        mid.emplace(key, idx);
        return idx;
      };
      std::vector<std::array<uint32_t, 3>> next;
      for (const auto& t : tris) {
        const uint32_t ab = midpoint(t[0], t[1]), bc = midpoint(t[1], t[2]), ca = midpoint(t[2], t[0]);
        next.push_back({t[0], ab, ca});
        next.push_back({ab, t[1], bc});
        next.push_back({ca, bc, t[2]});
        next.push_back({ab, bc, ca});
      }
      tris = std::move(next);
    }
    Mesh& mesh = MeshFor(material);
    const auto base = static_cast<uint32_t>(mesh.vertices.size());
    for (size_t k = 0; k < verts.size(); ++k) {
      const float jitter = 0.8f + 0.35f * HashUnit(HashCombine(seed, k));
      const Vec3f v = verts[k] * radius * jitter;
      mesh.vertices.emplace_back(center.x() + v.x(), center.y() + v.y(), center.z() + v.z() * squash);
    }
    for (const auto& t : tris) mesh.triangles.push_back({base + t[0], base + t[1], base + t[2]});
  }

 private:
  Town* town_;
  std::map<uint32_t, size_t> mesh_of_material_;
};

Vec3f Jitter(std::mt19937_64& rng, const Vec3f& c, float amount) {
  Vec3f out;
  for (int k = 0; k < 3; ++k) {
    out[k] = std::clamp(c[k] + static_cast<float>(Uniform(rng, -amount, amount)), 0.02f, 0.98f);
  }
  return out;
}

Material MakeFacade(std::mt19937_64& rng) {
  Material m;
  m.kind = MaterialKind::kFacade;
  m.seed = rng();
  const double pick = Uniform01(rng);
  if (pick < 0.35) {
    m.pattern = WallPattern::kBrick;
    static const Vec3f kBricks[] = {{0.55f, 0.27f, 0.20f}, {0.62f, 0.36f, 0.25f},
                                    {0.45f, 0.25f, 0.20f}, {0.70f, 0.55f, 0.40f}};
    m.color = Jitter(rng, kBricks[UniformInt(rng, 0, 3)], 0.04f);
    m.color2 = Vec3f(0.72f, 0.70f, 0.66f);  // mortar
  } else if (pick < 0.8) {
    m.pattern = WallPattern::kPlaster;
    static const Vec3f kPlasters[] = {{0.85f, 0.80f, 0.68f}, {0.88f, 0.88f, 0.85f},
                                      {0.86f, 0.78f, 0.50f}, {0.65f, 0.72f, 0.78f},
                                      {0.85f, 0.62f, 0.55f}, {0.70f, 0.70f, 0.66f}};
    m.color = Jitter(rng, kPlasters[UniformInt(rng, 0, 5)], 0.04f);
    // Window frames: white, or dark wood/metal for contrast on pale walls.
    static const Vec3f kFrames[] = {{0.95f, 0.95f, 0.93f}, {0.25f, 0.18f, 0.12f}, {0.18f, 0.20f, 0.22f}};
    m.color2 = kFrames[UniformInt(rng, 0, 2)];
  } else {
    m.pattern = WallPattern::kPanels;
    m.color = Jitter(rng, Vec3f(0.58f, 0.60f, 0.63f), 0.06f);
    m.color2 = Vec3f(0.35f, 0.36f, 0.38f);
  }
  m.floor_height = static_cast<float>(Uniform(rng, 2.9, 3.6));
  m.window_width = static_cast<float>(Uniform(rng, 0.9, 1.6));
  m.window_height = static_cast<float>(Uniform(rng, 1.2, 1.8));
  m.column_spacing = std::max(m.window_width + 0.7f, static_cast<float>(Uniform(rng, 1.9, 3.2)));
  m.shop_front = Bernoulli(rng, 0.5);
  m.blank_sides = Bernoulli(rng, 0.5);
  return m;
}

}  // namespace

void TownOptions::Check() const {
  auto fail = [](const std::string& m) { throw std::invalid_argument("TownOptions: " + m); };
  if (!(block_period_m >= 30.0 && block_period_m <= 500.0)) fail("block_period_m must be in [30, 500]");
  if (!(road_width_m >= 6.0 && road_width_m + 2 * pavement_width_m + 16.0 <= block_period_m)) {
    fail("road_width_m must be >= 6 and leave >= 16 m of building land per block");
  }
  if (!(lane_marking_offset_m > 0 && lane_marking_offset_m < road_width_m / 2)) {
    fail("lane_marking_offset_m must be inside the road");
  }
  if (!(pavement_width_m >= 1.5)) fail("pavement_width_m must be >= 1.5");
  if (!(kerb_height_m > 0 && kerb_height_m < 0.5)) fail("kerb_height_m must be in (0, 0.5)");
  if (!(building_min_height_m >= 3 && building_max_height_m >= building_min_height_m &&
        building_max_height_m <= 200)) {
    fail("building heights must satisfy 3 <= min <= max <= 200");
  }
  if (!(parked_car_probability >= 0 && parked_car_probability <= 1)) {
    fail("parked_car_probability must be in [0, 1]");
  }
  if (margin_blocks < 1 || margin_blocks > 20) fail("margin_blocks must be in [1, 20]");
}

size_t Town::NumTriangles() const {
  size_t n = 0;
  for (const Mesh& m : meshes) n += m.triangles.size();
  return n;
}

Town BuildTown(const TownOptions& options, const Eigen::Vector2i& route_min_node,
               const Eigen::Vector2i& route_max_node) {
  options.Check();
  Town town;
  town.options = options;
  town.min_node = route_min_node - Eigen::Vector2i::Constant(options.margin_blocks);
  town.max_node = route_max_node + Eigen::Vector2i::Constant(options.margin_blocks);
  TownBuilder b(&town);
  std::mt19937_64 rng(HashCombine(options.seed, 0x746f776eULL));  // "town"

  const auto P = static_cast<float>(options.block_period_m);
  const auto W = static_cast<float>(options.road_width_m);
  const auto pw = static_cast<float>(options.pavement_width_m);
  const auto kh = static_cast<float>(options.kerb_height_m);

  auto shared = [&](MaterialKind kind, Vec3f color, Vec3f color2 = Vec3f(0.3f, 0.3f, 0.3f)) {
    Material m;
    m.kind = kind;
    m.color = color;
    m.color2 = color2;
    m.seed = rng();
    return b.AddMaterial(m);
  };
  const uint32_t road = shared(MaterialKind::kRoad, {0.30f, 0.30f, 0.31f}, {0.92f, 0.92f, 0.88f});
  const uint32_t pavement = shared(MaterialKind::kPavement, {0.60f, 0.58f, 0.55f}, {0.75f, 0.74f, 0.72f});
  const uint32_t grass = shared(MaterialKind::kGrass, {0.33f, 0.42f, 0.20f}, {0.45f, 0.40f, 0.25f});
  const uint32_t glass = shared(MaterialKind::kGlass, {0.10f, 0.13f, 0.16f});
  const uint32_t tyre = shared(MaterialKind::kTyre, {0.05f, 0.05f, 0.05f});
  const uint32_t metal = shared(MaterialKind::kMetal, {0.45f, 0.46f, 0.48f});
  const uint32_t trunk = shared(MaterialKind::kTrunk, {0.30f, 0.22f, 0.15f});
  const uint32_t foliage = shared(MaterialKind::kFoliage, {0.20f, 0.38f, 0.15f}, {0.35f, 0.50f, 0.18f});
  const uint32_t sign_red = shared(MaterialKind::kSignPlate, {0.75f, 0.10f, 0.10f}, {0.95f, 0.95f, 0.95f});
  const uint32_t sign_blue = shared(MaterialKind::kSignPlate, {0.10f, 0.25f, 0.70f}, {0.95f, 0.95f, 0.95f});

  const float x0 = town.min_node.x() * P - W / 2, x1 = town.max_node.x() * P + W / 2;
  const float y0 = town.min_node.y() * P - W / 2, y1 = town.max_node.y() * P + W / 2;
  b.AddQuad(road, {x0, y0, 0}, {x1, y0, 0}, {x1, y1, 0}, {x0, y1, 0});
  constexpr float kFar = 2000.0f;
  b.AddQuad(grass, {x0 - kFar, y0 - kFar, 0}, {x1 + kFar, y0 - kFar, 0}, {x1 + kFar, y0, 0}, {x0 - kFar, y0, 0});
  b.AddQuad(grass, {x0 - kFar, y1, 0}, {x1 + kFar, y1, 0}, {x1 + kFar, y1 + kFar, 0}, {x0 - kFar, y1 + kFar, 0});
  b.AddQuad(grass, {x0 - kFar, y0, 0}, {x0, y0, 0}, {x0, y1, 0}, {x0 - kFar, y1, 0});
  b.AddQuad(grass, {x1, y0, 0}, {x1 + kFar, y0, 0}, {x1 + kFar, y1, 0}, {x1, y1, 0});

  for (int i = town.min_node.x(); i < town.max_node.x(); ++i) {
    for (int j = town.min_node.y(); j < town.max_node.y(); ++j) {
      const float bx0 = i * P + W / 2, bx1 = (i + 1) * P - W / 2;
      const float by0 = j * P + W / 2, by1 = (j + 1) * P - W / 2;
      b.AddBox(pavement, {bx0, by0, 0}, {bx1, by1, kh});
      const float ix0 = bx0 + pw, ix1 = bx1 - pw, iy0 = by0 + pw, iy1 = by1 - pw;
      constexpr float kMaxDepth = 14.0f;
      // Four rows of buildings facing the four streets; the side rows stay clear of the corners.
      for (int side = 0; side < 4; ++side) {
        const bool along_x = side < 2;
        float u = along_x ? ix0 : iy0 + kMaxDepth;
        const float u_end = along_x ? ix1 : iy1 - kMaxDepth;
        while (u_end - u > 4.0f) {
          if (Bernoulli(rng, 0.15)) u += static_cast<float>(Uniform(rng, 2.0, 5.0));  // an alley
          float w = static_cast<float>(Uniform(rng, 7.0, 16.0));
          if (u_end - (u + w) < 7.0f) w = u_end - u;
          if (w < 4.0f) break;
          const float depth = static_cast<float>(Uniform(rng, 9.0, kMaxDepth));
          const float setback = Bernoulli(rng, 0.6) ? 0.0f : static_cast<float>(Uniform(rng, 0.3, 1.5));
          const double hr = Uniform01(rng);
          const float h = static_cast<float>(options.building_min_height_m +
                                             hr * hr * (options.building_max_height_m -
                                                        options.building_min_height_m));
          Vec3f lo, hi;
          if (side == 0) {  // south row, front faces -y
            lo = {u, iy0 + setback, kh}, hi = {u + w, iy0 + setback + depth, h};
          } else if (side == 1) {  // north row, front faces +y
            lo = {u, iy1 - setback - depth, kh}, hi = {u + w, iy1 - setback, h};
          } else if (side == 2) {  // west row, front faces -x
            lo = {ix0 + setback, u, kh}, hi = {ix0 + setback + depth, u + w, h};
          } else {  // east row, front faces +x
            lo = {ix1 - setback - depth, u, kh}, hi = {ix1 - setback, u + w, h};
          }
          Material m = MakeFacade(rng);
          m.box_min = lo;
          m.box_max = hi;
          m.front_axis = along_x ? 0 : 1;
          m.door_u = static_cast<float>(Uniform(rng, 0.8, std::max(1.0, w - 2.0)));
          b.AddBox(b.AddMaterial(m), lo, hi);
          u += w;
        }
      }
      // Street furniture along the four block edges, on the pavement near the kerb.
      for (int side = 0; side < 4; ++side) {
        const bool along_x = side < 2;
        const float lo = along_x ? bx0 : by0, hi = along_x ? bx1 : by1;
        // Coordinate across the edge and the outward direction (towards the road).
        const float across = side == 0 ? by0 : side == 1 ? by1 : side == 2 ? bx0 : bx1;
        const float out = (side == 0 || side == 2) ? -1.0f : 1.0f;
        auto at = [&](float along, float inset, float z) {
          const float c = across - out * inset;
          return along_x ? Vec3f(along, c, z) : Vec3f(c, along, z);
        };
        if (Bernoulli(rng, 0.6)) {  // a traffic sign near the corner
          const float a = lo + 2.0f;
          b.AddBox(metal, at(a, 0.4f, kh) - Vec3f(0.04f, 0.04f, 0), at(a, 0.4f, 2.6f) + Vec3f(0.04f, 0.04f, 0));
          const Vec3f c = at(a, 0.4f, 2.25f);
          const Vec3f half = along_x ? Vec3f(0.02f, 0.32f, 0.32f) : Vec3f(0.32f, 0.02f, 0.32f);
          b.AddBox(Bernoulli(rng, 0.5) ? sign_red : sign_blue, c - half, c + half, true);
        }
        for (float a = lo + 5.0f + static_cast<float>(Uniform(rng, 0, 4)); a < hi - 5.0f;
             a += static_cast<float>(Uniform(rng, 7.0, 12.0))) {
          const double kind = Uniform01(rng);
          if (kind < 0.45) {  // tree
            const float r = static_cast<float>(Uniform(rng, 1.0, 1.4));
            const float zc = static_cast<float>(Uniform(rng, 3.2, 4.2));
            b.AddBox(trunk, at(a, 1.5f, kh) - Vec3f(0.13f, 0.13f, 0), at(a, 1.5f, zc) + Vec3f(0.13f, 0.13f, 0));
            b.AddBlob(foliage, at(a, 1.5f, zc + 0.4f), r, 1.25f, rng());
          } else if (kind < 0.65) {  // lamp post with an arm over the road
            b.AddBox(metal, at(a, 0.5f, kh) - Vec3f(0.08f, 0.08f, 0), at(a, 0.5f, 6.0f) + Vec3f(0.08f, 0.08f, 0));
            const Vec3f p0 = at(a, 0.5f, 5.9f), p1 = at(a, -1.0f, 6.0f);
            b.AddBox(metal, p0.cwiseMin(p1) - Vec3f(0.05f, 0.05f, 0), p0.cwiseMax(p1) + Vec3f(0.05f, 0.05f, 0), true);
            const Vec3f head = at(a, -1.0f, 5.85f);
            b.AddBox(metal, head - Vec3f(0.25f, 0.25f, 0.1f), head + Vec3f(0.25f, 0.25f, 0.1f), true);
          }
        }
      }
    }
  }

  // Parked cars in the parking strips along both sides of every street segment.
  static const Vec3f kCarColors[] = {{0.85f, 0.85f, 0.85f}, {0.08f, 0.08f, 0.09f},
                                     {0.60f, 0.62f, 0.64f}, {0.65f, 0.08f, 0.07f},
                                     {0.10f, 0.20f, 0.55f}, {0.30f, 0.31f, 0.33f},
                                     {0.20f, 0.40f, 0.25f}, {0.80f, 0.70f, 0.30f}};
  const float strip = W / 2 - 1.05f;  // car edge 0.15 m from the kerb
  for (int axis = 0; axis < 2; ++axis) {
    const int na = axis == 0 ? town.max_node.x() - town.min_node.x() : town.max_node.y() - town.min_node.y();
    const int nb = axis == 0 ? town.max_node.y() - town.min_node.y() + 1 : town.max_node.x() - town.min_node.x() + 1;
    for (int a = 0; a < na; ++a) {
      for (int bi = 0; bi < nb; ++bi) {
        const float s0 = (axis == 0 ? town.min_node.x() : town.min_node.y()) * P + a * P;
        const float line = (axis == 0 ? town.min_node.y() : town.min_node.x()) * P + bi * P;
        for (int side = -1; side <= 1; side += 2) {
          for (float s = s0 + 12.0f; s + 6.5f <= s0 + P - 12.0f; s += 6.5f) {
            if (!Bernoulli(rng, options.parked_car_probability)) continue;
            const float len = static_cast<float>(Uniform(rng, 3.9, 4.7));
            const float wid = 1.75f;
            const float along = s + 3.25f + static_cast<float>(Uniform(rng, -0.6, 0.6));
            const float lateral = line + side * (strip + static_cast<float>(Uniform(rng, -0.1, 0.1)));
            const float yaw = (axis == 0 ? 0.0f : 1.5707963f) + static_cast<float>(Uniform(rng, -0.03, 0.03));
            auto world = [&](float u, float v, float z) {
              return axis == 0 ? Vec3f(along + u, lateral + v, z) : Vec3f(lateral + v, along + u, z);
            };
            Material body;
            body.kind = MaterialKind::kCarBody;
            body.color = Jitter(rng, kCarColors[UniformInt(rng, 0, 7)], 0.02f);
            body.seed = rng();
            const uint32_t body_id = b.AddMaterial(body);
            b.AddOrientedBox(body_id, world(0, 0, 0.65f), {len / 2, wid / 2, 0.35f}, yaw);
            b.AddOrientedBox(glass, world(-0.15f * len, 0, 1.22f), {0.28f * len, wid / 2 - 0.08f, 0.22f}, yaw);
            for (int wx = -1; wx <= 1; wx += 2) {
              for (int wy = -1; wy <= 1; wy += 2) {
                b.AddOrientedBox(tyre, world(wx * (len / 2 - 0.8f), wy * (wid / 2 - 0.05f), 0.32f),
                                 {0.32f, 0.12f, 0.32f}, yaw);
              }
            }
          }
        }
      }
    }
  }
  return town;
}

}  // namespace hsdslam::synth
