// Least-squares alignment of two point sets (Umeyama 1991): dst ~ s * R * src + t.
#pragma once

#include <vector>

#include "geometry/sim3.h"

namespace hsdslam::geometry {

struct AlignmentResult {
  Sim3 T_dst_src;  // scale 1 when estimated without scale
  double rmse = 0.0;
};

// Throws std::invalid_argument for fewer than 3 pairs, mismatched sizes or degenerate input.
AlignmentResult UmeyamaAlign(const std::vector<Vec3>& src, const std::vector<Vec3>& dst,
                             bool with_scale);

}  // namespace hsdslam::geometry
