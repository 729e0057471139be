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
  int outliers_erased = 0;
  bool ran = false;
  bool aborted = false;
};

// Local BA around kf: it and its covisible keyframes move; keyframes that see those points but are
// not covisible stay fixed (so does the map's first keyframe). One pass of 10 iterations, then
// observations with chi2 above the 95% bound (or behind a camera) are erased. The map lock is held
// while the problem is built and the result written back, not while Ceres solves. `abort` (may be
// null) stops the solve early.
LocalBAStats LocalBundleAdjustment(const std::shared_ptr<KeyFrame>& kf, Map& map,
                                   const std::atomic<bool>* abort, int iterations = 10);

}  // namespace hsdslam::sparse
