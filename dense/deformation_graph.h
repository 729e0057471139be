// An ElasticFusion-style embedded deformation graph (Sumner et al. 2007) that bends the surfel map
// into place after a loop closure. Nodes are surfels sampled in init-time order; each node j holds
// an affine map (R_j, t_j) around its position g_j, and a point v with a time is moved by the
// weighted maps of the nodes nearest to it in time and space:
//   v' = sum_j w_j [R_j (v - g_j) + g_j + t_j].
// Optimisation (Ceres, autodiff) minimises w_rot E_rot + w_reg E_reg + w_con E_con.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "dense/surfel_map.h"
#include "geometry/se3.h"

namespace hsdslam::dense {

inline constexpr int kMaxGraphNeighbours = 8;

struct DeformationGraphOptions {
  int k = 4;                         // neighbours per vertex and per node (even)
  int node_every_n_surfels = 5000;   // node spacing in init-time order (EF: every 5000th surfel)
  int max_nodes = 1024;              // the spacing grows when the map would give more
  int candidate_window = 20;         // nodes around the nearest-in-time one searched by distance
  double w_rot = 1.0;
  double w_reg = 10.0;
  double w_con = 100.0;
  int max_iterations = 10;           // Levenberg-Marquardt iterations
  int num_threads = 1;               // Ceres threads (1 keeps runs bit-identical)
  // Acceptance (EF global-loop test). Nothing to fix below this mean constraint error (m).
  double min_mean_error_before = 0.06;
  // After optimisation: mean point/pin constraint error (m) and total weighted squared residual.
  // EF uses 3e-4 m and 0.12 for its 50-point fern loops. In the synthetic 1.8 m loop test a
  // consistent set ends at 1.5e-4 m / 0.005 and a contradictory one at 0.6 m / 6750; the looser
  // defaults leave room for real constraints that disagree by centimetres of depth noise and for
  // larger graphs, and still reject contradictions by orders of magnitude.
  double max_mean_error_after = 0.02;
  // ... or, when larger, this fraction of the mean error before (0 = off): a large correction
  // from noisy depth is accepted once the graph has removed most of it.
  double max_relative_error_after = 0.0;
  double max_total_cost_after = 5.0;
  void Check() const;
};

struct DeformationNode {
  Eigen::Vector3d g = Eigen::Vector3d::Zero();   // position (world)
  int32_t time = 0;                              // init time of the sampled surfel
  Eigen::Matrix3d R = Eigen::Matrix3d::Identity();  // affine, not forced onto SO(3)
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
};

// The nodes that move a vertex and their normalised weights.
struct NodeInfluence {
  int count = 0;
  std::array<int, kMaxGraphNeighbours> node{};
  std::array<double, kMaxGraphNeighbours> weight{};
};

struct DeformationConstraint {
  enum class Type {
    kPoint,     // phi(source) -> target, source deformed at source_time
    kPin,       // target == source, placed at the target's time: keeps old geometry in place
    kRelative,  // phi(source at source_time) -> phi(target at target_time), both deformed
  };
  Type type = Type::kPoint;
  Eigen::Vector3d source = Eigen::Vector3d::Zero();
  int32_t source_time = 0;
  Eigen::Vector3d target = Eigen::Vector3d::Zero();
  int32_t target_time = 0;  // used by kRelative only

  static DeformationConstraint Point(const Eigen::Vector3d& source, int32_t source_time,
                                     const Eigen::Vector3d& target);
  static DeformationConstraint Pin(const Eigen::Vector3d& point, int32_t time);
  static DeformationConstraint Relative(const Eigen::Vector3d& a, int32_t a_time,
                                        const Eigen::Vector3d& b, int32_t b_time);
};

struct DeformationResult {
  bool accepted = false;
  std::string reason;             // why not accepted (empty when accepted)
  int iterations = 0;             // Ceres iterations run
  double cost_before = 0.0;       // total weighted squared residual (no 1/2)
  double cost_after = 0.0;
  double mean_error_before = 0.0;  // mean |phi(s) - q| over point and pin constraints (m)
  double mean_error_after = 0.0;
  double solve_seconds = 0.0;     // informative only
};

class DeformationGraph {
 public:
  explicit DeformationGraph(DeformationGraphOptions options = {});

  const DeformationGraphOptions& options() const { return options_; }

  // Nodes from every Nth surfel in init-time order (N = node_every_n_surfels, grown to respect
  // max_nodes and shrunk so that there are at least k + 1 nodes). Throws std::invalid_argument
  // when the map has fewer than k + 1 surfels. Resets the deformation.
  void SampleFromMap(const SurfelMap& map);
  // Nodes from given positions and times (sorted by time here, stably). Needs >= k + 1 finite
  // nodes. Resets the deformation.
  void SetNodes(const std::vector<Eigen::Vector3d>& positions, const std::vector<int32_t>& times);

  size_t NumNodes() const { return nodes_.size(); }
  const std::vector<DeformationNode>& nodes() const { return nodes_; }
  // Sequential-in-time graph edges of node j (k of them).
  const std::vector<int>& Neighbours(int j) const { return neighbours_.at(j); }
  // True once an accepted optimisation changed the nodes; Deform* are identities otherwise.
  bool deformed() const { return deformed_; }
  // Back to R = I, t = 0.
  void Reset();

  // Throws std::invalid_argument for a non-finite `v` or an empty graph.
  NodeInfluence Influence(const Eigen::Vector3d& v, int32_t time) const;

  // Optimises the node maps for the constraints and applies EF's acceptance test. On rejection
  // the graph is reset (the Deform* calls then move nothing) and `reason` says why. Throws
  // std::invalid_argument for an empty graph or non-finite constraints.
  DeformationResult Optimize(const std::vector<DeformationConstraint>& constraints);

  Eigen::Vector3d DeformPoint(const Eigen::Vector3d& v, int32_t time) const;
  // R_j^-T blend, renormalised; the normal is looked up at the vertex `v`.
  Eigen::Vector3d DeformNormal(const Eigen::Vector3d& n, const Eigen::Vector3d& v,
                               int32_t time) const;
  // Camera centre as a point; rotation = SVD-orthonormalised sum_j w_j R_j R_world_cam.
  geometry::SE3 DeformPose(const geometry::SE3& T_world_cam, int32_t time) const;
  // Deforms every surfel (position and normal) by its init time t0; no-op when not deformed().
  void DeformMap(SurfelMap& map) const;

 private:
  void BuildConnectivity();
  double ConstraintError(const DeformationConstraint& c) const;
  double TotalCost(const std::vector<DeformationConstraint>& constraints) const;

  DeformationGraphOptions options_;
  std::vector<DeformationNode> nodes_;  // sorted by time
  std::vector<std::vector<int>> neighbours_;
  std::vector<Eigen::Matrix3d> normal_maps_;  // R_j^-T, refreshed after optimisation
  bool deformed_ = false;
};

}  // namespace hsdslam::dense
