// Descriptor matching between frames, keyframes and map points (ORB-SLAM's ORBmatcher).
#pragma once

#include <array>
#include <memory>
#include <set>
#include <utility>
#include <vector>

#include "sparse/frame.h"
#include "sparse/map.h"

namespace hsdslam::sparse {

inline constexpr int kThHigh = 100;
inline constexpr int kThLow = 50;
inline constexpr int kHistogramBins = 30;

// A map point predicted to be visible in a frame (the result of the frustum test).
struct ProjectionCandidate {
  std::shared_ptr<MapPoint> point;
  double u = 0, v = 0, u_right = -1;
  int level = 0;
  double view_cos = 0;
};

// Indices of the three most populated bins of an orientation histogram; a bin with fewer than 10%
// of the largest count is dropped (-1).
std::array<int, 3> ThreeLargestBins(const std::vector<std::vector<int>>& histogram);
// Bin of an angle difference in degrees.
int RotationBin(double angle_difference_deg);

class Matcher {
 public:
  // nn_ratio: best / second-best distance bound; check_orientation:
  // rotation-histogram filter.
  explicit Matcher(double nn_ratio = 0.6, bool check_orientation = true)
      : nn_ratio_(nn_ratio), check_orientation_(check_orientation) {}

  // Motion model: projects the last frame's points into `current` (pose set) within th *
  // scale[octave] pixels; no ratio test, Hamming <= TH_HIGH.
  int SearchByProjection(Frame& current, const Frame& last, double th) const;
  // Local map: candidates from the frustum test; ratio test between the two best on a level.
  int SearchByProjection(Frame& frame, const std::vector<ProjectionCandidate>& candidates,
                         double th) const;
  // Relocalisation: projects kf's points that are not in `already_found`.
  int SearchByProjection(Frame& frame, const KeyFrame& kf,
                         const std::set<std::shared_ptr<MapPoint>>& already_found, double th,
                         int max_distance) const;
  // BoW-node constrained matching of kf's map points to the frame's keypoints (both need BoW).
  int SearchByBoW(const KeyFrame& kf, const Frame& frame,
                  std::vector<std::shared_ptr<MapPoint>>* matches) const;
  // Unmatched keypoint pairs (idx1, idx2) satisfying the epipolar constraint between two keyframes,
  // for triangulation.
  int SearchForTriangulation(const KeyFrame& kf1, const KeyFrame& kf2,
                             std::vector<std::pair<int, int>>* pairs) const;
  // Projects points into kf and merges each with the keypoint's point or adds an observation.
  int Fuse(const std::shared_ptr<KeyFrame>& kf,
           const std::vector<std::shared_ptr<MapPoint>>& points, Map& map, double th = 3.0) const;

 private:
  double nn_ratio_;
  bool check_orientation_;
};

int DescriptorDistance(const cv::Mat& a, const uint8_t* b);

}  // namespace hsdslam::sparse
