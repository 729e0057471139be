// Depth maps as pictures, for previews and contact sheets.
#pragma once

#include <opencv2/core.hpp>

namespace hsdslam::depth {

// BGR image of a CV_32FC1 metric depth map: inverse depth between its 2nd and 98th percentiles
// through the magma colour map (near = bright); invalid (<= 0) pixels are black.
cv::Mat ColorizeDepth(const cv::Mat& depth);

}  // namespace hsdslam::depth
