// Motion-only and local bundle adjustment (ORB-SLAM3 V1.0 PoseOptimization and
// LocalBundleAdjustment) with Ceres.
#pragma once

#include <atomic>
#include <memory>
#include <mutex>

#include "sparse/frame.h"
#include "sparse/map.h"

namespace hsdslam::sparse {

inline constexpr double kChi2Mono = 5.991;    // 95% chi-square, 2 DoF
inline constexpr double kChi2Stereo = 7.815;  // 95% chi-square, 3 DoF

// Optimises frame.T_cam_world against its matched map points: 4 rounds of 10 iterations, each
// restarting from the initial pose, marking outliers (frame.outlier) between rounds; the Huber
// kernel is dropped for the last round. Returns the number of inlier matches. Needs a pose.
int OptimizePose(Frame& frame);

struct LocalBAStats {
  int keyframes = 0, fixed_keyframes = 0, points = 0, observations = 0;
  int fixed_dropped = 0;  // observers left out by max_fixed_keyframes
  int outliers_erased = 0;
  int behind = 0;  // observations of a point behind its keyframe, left out of the solve
  int iterations = 0;
  bool ran = false;
  bool aborted = false;
};

// The bounds that keep one local BA's cost independent of the map's size: when every keyframe is
// covisible with every other (a camera turning in place, a car waiting at a junction), ORB-SLAM's
// window (the keyframe and all its covisibles) grows with the map and so does each solve.
struct LocalBAOptions {
  int iterations = 10;
  // Optimised: the keyframe and its best covisibles by weight. Held fixed: the observers of local
  // points with most observations. 30 each: on the default render (file depth, seed 1) 20 / 30 /
  // 40 / unbounded gave t_rel 0.46 / 0.39 / 0.41 / 0.42 % (loop closing makes that spread mostly
  // chance); 7-Scenes never exceeds 18 optimised and 15 fixed (docs/BENCHMARKS.md).
  int max_keyframes = 30;
  int max_fixed_keyframes = 30;
  // Wall-clock budget per solve (Ceres max_solver_time_in_seconds); 0 = none. A time budget makes
  // the result depend on the machine's speed, so deterministic runs leave it at 0 and are bounded
  // by iterations and window size alone.
  double max_time_s = 0.0;
  void Check() const;
};

// One local BA in three steps, so that the solve can run while the map is in use: Build copies the
// window out of the map (under its lock), Solve works on the copy (no lock, touches no map object's
// state), Apply writes the result back and erases outlier observations (under the lock).
class LocalBAJob {
 public:
  // Returns nullptr when there is nothing to optimise (kf bad, no fixed keyframe, no points).
  static std::unique_ptr<LocalBAJob> Build(const std::shared_ptr<KeyFrame>& kf, Map& map,
                                           const LocalBAOptions& options, LocalBAStats* stats);
  ~LocalBAJob();
  LocalBAJob(const LocalBAJob&) = delete;
  LocalBAJob& operator=(const LocalBAJob&) = delete;
  // `abort` (may be null) stops the solve early.
  void Solve(const std::atomic<bool>* abort);
  LocalBAStats Apply(Map& map);
  const std::shared_ptr<KeyFrame>& keyframe() const;

 private:
  struct Data;
  explicit LocalBAJob(std::unique_ptr<Data> data);
  std::unique_ptr<Data> d_;
};

// Local BA around kf (Build, Solve, Apply in one go): it and its best covisible keyframes move;
// keyframes that see those points but are outside the window stay fixed (so does the map's first
// keyframe). One pass of options.iterations, then observations with chi2 above the 95% bound (or
// behind a camera) are erased. The map lock is held while the problem is built and the result
// written back, not while Ceres solves.
LocalBAStats LocalBundleAdjustment(const std::shared_ptr<KeyFrame>& kf, Map& map,
                                   const std::atomic<bool>* abort,
                                   const LocalBAOptions& options = {});

}  // namespace hsdslam::sparse
