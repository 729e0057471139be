// Essential-graph optimisation of ORB-SLAM's loop correction (Optimizer::OptimizeEssentialGraph)
// for RGB-D maps: the scale is observable, so every vertex is an SE3 pose (Sim3 with s = 1).
#pragma once

#include <cstdint>
#include <map>
#include <vector>

#include "geometry/se3.h"

namespace hsdslam::sparse {

struct PoseGraphEdge {
  uint64_t i = 0, j = 0;
  geometry::SE3 T_j_i;  // measured: camera i expressed in camera j (T_jw * T_iw^-1)
  double weight = 1.0;  // scales the (identity) information
};

struct PoseGraphOptions {
  int iterations = 20;  // ORB-SLAM: 20 Levenberg-Marquardt iterations
  void Check() const;   // throws std::invalid_argument
};

struct PoseGraphStats {
  double initial_cost = 0, final_cost = 0;
  int iterations = 0;
  int edges = 0;
};

// Optimises the world->camera poses T_cam_world of `poses` (by id) so that T_jw * T_iw^-1 matches
// each edge's measurement; residual = Log(T_j_i^-1 * T_jw * T_iw^-1) with identity information.
// Vertices in `fixed` stay put; edges naming unknown ids throw std::invalid_argument.
PoseGraphStats OptimizePoseGraph(std::map<uint64_t, geometry::SE3>* T_cam_world,
                                 const std::vector<PoseGraphEdge>& edges,
                                 const std::vector<uint64_t>& fixed, const PoseGraphOptions& o);

}  // namespace hsdslam::sparse
