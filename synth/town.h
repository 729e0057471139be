// The procedural town: a grid of roads with markings and kerbs, blocks of buildings with varied
// facades, parked cars, lamp posts, signs and trees, as triangle meshes with one material each.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

namespace hsdslam::synth {

enum class MaterialKind : uint8_t {
  kRoad,      // asphalt with lane markings and zebra crossings, from the grid geometry
  kPavement,  // paving slabs on top, kerb stone on the sides
  kFacade,    // walls with windows, doors, shop signs, and the roof; the box gives facade coordinates
  kCarBody,
  kGlass,
  kTyre,
  kMetal,
  kSignPlate,
  kTrunk,
  kFoliage,
  kGrass,
};

enum class WallPattern : uint8_t { kBrick, kPlaster, kPanels };

struct Material {
  MaterialKind kind = MaterialKind::kRoad;
  Eigen::Vector3f color{0.5f, 0.5f, 0.5f};   // base albedo, RGB in [0, 1]
  Eigen::Vector3f color2{0.3f, 0.3f, 0.3f};  // secondary (window frame, sign rim, mortar)
  uint64_t seed = 0;
  // Facades: the building's box, floor height, window grid and ground-floor kind.
  Eigen::Vector3f box_min = Eigen::Vector3f::Zero(), box_max = Eigen::Vector3f::Zero();
  WallPattern pattern = WallPattern::kPlaster;
  float floor_height = 3.2f, window_width = 1.2f, window_height = 1.5f, column_spacing = 3.0f;
  bool shop_front = false;    // ground floor: shop windows under a lettered sign band
  bool blank_sides = false;   // side walls without windows (low-texture regions)
  float door_u = 0.0f;        // door position along the front wall
  int front_axis = 0;         // 0: front faces +-y (wall runs along x); 1: front faces +-x
};

struct Mesh {
  std::vector<Eigen::Vector3f> vertices;
  std::vector<std::array<uint32_t, 3>> triangles;
  uint32_t material = 0;
};

struct TownOptions {
  double block_period_m = 60.0;  // must match the route's
  double road_width_m = 10.0;
  double lane_marking_offset_m = 3.5;  // solid line between the lane and the parking strip
  double pavement_width_m = 3.0;
  double kerb_height_m = 0.15;
  double building_min_height_m = 6.0;
  double building_max_height_m = 24.0;
  double parked_car_probability = 0.55;  // per parking slot
  int margin_blocks = 2;                 // town extends this far beyond the route
  uint64_t seed = 1;
  void Check() const;
};

struct Town {
  TownOptions options;
  Eigen::Vector2i min_node = Eigen::Vector2i::Zero(), max_node = Eigen::Vector2i::Zero();
  std::vector<Material> materials;
  std::vector<Mesh> meshes;
  size_t NumTriangles() const;
};

// Builds a town covering grid nodes [min_node, max_node] (route's extent; margins added here).
Town BuildTown(const TownOptions& options, const Eigen::Vector2i& route_min_node,
               const Eigen::Vector2i& route_max_node);

}  // namespace hsdslam::synth
