// Global bundle adjustment of the loop closer (ORB-SLAM3 Optimizer::GlobalBundleAdjustemnt and the
// merge of RunGlobalBundleAdjustment): every keyframe and map point of a snapshot, the map's first
// keyframe fixed. Solving needs no lock (it works on the snapshot); merging writes the result into
// the live map, carrying keyframes and points created meanwhile along with their spanning-tree
// parent / reference keyframe, so nothing added during the solve is discarded.
#pragma once

#include <Eigen/Core>
#include <atomic>
#include <cstdint>
#include <map>
#include <optional>
#include <vector>

#include "geometry/se3.h"
#include "sparse/map.h"

namespace hsdslam::sparse {

struct MapSnapshot {
  struct Observation {
    size_t kf_slot = 0, point_slot = 0;
    double u = 0, v = 0, u_right = -1, inv_sigma = 1;
  };
  std::vector<uint64_t> kf_ids;
  std::vector<geometry::SE3> T_cam_world;
  std::vector<uint64_t> point_ids;
  std::vector<Eigen::Vector3d> positions;
  std::vector<Observation> observations;
  double fx = 0, fy = 0, cx = 0, cy = 0, bf = 0;
  std::optional<uint64_t> fixed_kf_id;
};

// Copies the map (the caller holds the map mutex).
MapSnapshot SnapshotMap(const Map& map);

struct GlobalBAResult {
  std::map<uint64_t, geometry::SE3> T_cam_world;
  std::map<uint64_t, Eigen::Vector3d> positions;
  double initial_cost = 0, final_cost = 0;
  int iterations = 0;
  bool aborted = false;
};

// `iterations` Levenberg-Marquardt iterations (LoopClosingOptions::global_ba_iterations) with the
// Huber kernel of local BA; `abort` (may be null) stops it early (the result is then marked
// aborted).
GlobalBAResult GlobalBundleAdjustment(const MapSnapshot& snapshot, int iterations,
                                      const std::atomic<bool>* abort);

struct GlobalBAMergeStats {
  size_t keyframes_from_ba = 0, keyframes_propagated = 0, keyframes_unreached = 0;
  size_t points_from_ba = 0, points_propagated = 0;
};

// Writes the result into the map (the caller holds the map mutex).
GlobalBAMergeStats MergeGlobalBAResult(const GlobalBAResult& result, Map& map);

}  // namespace hsdslam::sparse
