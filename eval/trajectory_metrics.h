// Trajectory accuracy: association of an estimate with ground truth, ATE after Umeyama
// alignment, RPE over a frame delta, and the KITTI odometry devkit's t_rel / r_rel.
#pragma once

#include <cstddef>
#include <filesystem>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "geometry/se3.h"
#include "geometry/sim3.h"
#include "io/trajectory.h"

namespace hsdslam::eval {

enum class Association { kByIndex, kByTimestamp };
enum class Alignment { kNone, kSE3, kSim3 };

// Parses "none" / "se3" / "sim3"; throws std::invalid_argument otherwise.
Alignment ParseAlignment(const std::string& name);
std::string AlignmentName(Alignment alignment);

struct TrajectoryEvalOptions {
  Association association = Association::kByTimestamp;
  // Bound on |t_gt - t_est| for timestamp association; 0.01 s is what the reference values use.
  double max_dt = 0.01;
  Alignment alignment = Alignment::kSE3;
  int rpe_delta = 1;  // frames between the two poses of an RPE pair
  int kitti_step = 10;  // devkit: a start frame every 10th frame
  std::vector<double> kitti_lengths_m = {100, 200, 300, 400, 500, 600, 700, 800};

  void Check() const;  // throws std::invalid_argument
};

// Pairs of poses (ground truth, estimate) that describe the same instant.
struct AssociatedPoses {
  std::vector<geometry::SE3> gt;   // T_world_cam of the ground truth
  std::vector<geometry::SE3> est;  // T_world'_cam of the estimate (its own world frame)
  std::vector<double> stamps;      // ground-truth stamps of the pairs
  std::vector<size_t> gt_index;
  std::vector<size_t> est_index;
  size_t size() const { return gt.size(); }
};

// KITTI files: pose i with pose i; throws std::invalid_argument when the lengths differ.
AssociatedPoses AssociateByIndex(const io::Trajectory& gt, const io::Trajectory& est);
// For each stamp of the shorter trajectory the nearest stamp of the other one, kept when
// |dt| <= max_dt. Both stamp lists must be sorted (the readers enforce this).
AssociatedPoses AssociateByTimestamp(const io::Trajectory& gt, const io::Trajectory& est,
                                     double max_dt);

struct ErrorStats {
  double rmse = 0.0;
  double mean = 0.0;
  double median = 0.0;  // numpy convention: the mean of the two middle values for even counts
  double max = 0.0;
  double min = 0.0;
  size_t count = 0;
};
// Throws std::invalid_argument on an empty list.
ErrorStats ComputeStats(std::vector<double> values);

struct AteResult {
  Alignment alignment = Alignment::kSE3;
  geometry::Sim3 T_gt_est;  // maps estimate positions onto the ground truth
  ErrorStats stats;
  std::vector<double> errors;  // per associated pair, metres
  std::vector<geometry::Vec3> aligned_est_positions;
};
AteResult ComputeAte(const AssociatedPoses& poses, Alignment alignment);

struct RpeResult {
  int delta = 1;
  ErrorStats trans_m;
  ErrorStats rot_deg;
};
// E_i = (G_i^-1 G_{i+d})^-1 (P_i^-1 P_{i+d}); `scale` multiplies the estimate's translations
// (the Sim3 scale for monocular input, 1 otherwise).
RpeResult ComputeRpe(const AssociatedPoses& poses, int delta, double scale = 1.0);

struct KittiLengthResult {
  double length_m = 0.0;
  double t_rel_percent = 0.0;
  double r_rel_deg_per_100m = 0.0;
  size_t pairs = 0;
};
struct KittiResult {
  double gt_path_length_m = 0.0;
  size_t pairs = 0;  // (start frame, length) pairs over all lengths
  // Mean over all (start, length) pairs, not over lengths; empty when there is no pair.
  std::optional<double> t_rel_percent;
  std::optional<double> r_rel_deg_per_100m;
  std::vector<KittiLengthResult> per_length;  // only lengths with at least one pair
  std::string note;  // why there are no pairs, when there are none
};
// The devkit's definition: path distance along the ground truth, start frames every `step`,
// last frame = first one farther than start + length, E = (P_f^-1 P_l)^-1 (G_f^-1 G_l).
KittiResult ComputeKittiRelative(const AssociatedPoses& poses, int step,
                                 const std::vector<double>& lengths_m, double scale = 1.0);

struct TrajectoryEvaluation {
  size_t gt_poses = 0;
  size_t est_poses = 0;
  Association association = Association::kByTimestamp;
  size_t pairs = 0;
  AteResult ate;
  RpeResult rpe;
  KittiResult kitti;
  std::vector<geometry::Vec3> gt_positions;  // ground truth of each pair, for plots
  std::vector<double> gt_distance_m;         // path distance at each pair, for plots
};

// Associates, aligns and computes every metric. With Sim3 alignment the relative metrics see
// the estimate scaled by the alignment's scale (as evo does with -as); rigid alignment does not
// change them. Throws std::invalid_argument when too few poses associate.
TrajectoryEvaluation EvaluateTrajectory(const io::Trajectory& gt, const io::Trajectory& est,
                                        const TrajectoryEvalOptions& options);

enum class FileFormat { kAuto, kKitti, kTum };
// Parses "auto" / "kitti" / "tum"; throws std::invalid_argument otherwise.
FileFormat ParseFileFormat(const std::string& name);

struct TrajectoryFiles {
  io::Trajectory gt;
  io::Trajectory est;
  // By index when both files are KITTI, else by timestamp.
  Association association = Association::kByTimestamp;
  std::string note;  // set when the two files have different formats
};
// Reads both files (io::IoError naming the file on bad input). With kAuto each file's format
// is detected from its content.
TrajectoryFiles ReadTrajectoryFiles(const std::filesystem::path& gt_file,
                                    const std::filesystem::path& est_file, FileFormat format);

// JSON with nested objects so that "ate.rmse", "kitti.per_length", ... are paths.
nlohmann::json ToJson(const TrajectoryEvaluation& evaluation);
// A human-readable table.
std::string FormatTable(const TrajectoryEvaluation& evaluation);

}  // namespace hsdslam::eval
