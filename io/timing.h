// Small timing and order-statistic helpers shared by every module (one home, one convention).
#pragma once

#include <chrono>
#include <vector>

namespace hsdslam::io {

// Milliseconds of wall time since `t0`.
inline double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Median with numpy's convention (the mean of the two middle values for an even count); 0 for an
// empty list, so callers summarising an empty run never read past the end.
double Median(std::vector<double> values);

// The p-th percentile (0 <= p <= 100) by linear interpolation between closest ranks (numpy's
// default); 0 for an empty list. Throws std::invalid_argument for p outside [0, 100].
double Percentile(std::vector<double> values, double p);

}  // namespace hsdslam::io
