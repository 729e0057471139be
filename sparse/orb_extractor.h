// ORB features as ORB-SLAM3 extracts them: an image pyramid, FAST per grid cell with a fallback
// threshold, a quadtree that spreads the keypoints evenly, intensity-centroid orientation and
// steered 256-bit BRIEF descriptors.
#pragma once

#include <cstdint>
#include <vector>

#include <opencv2/core.hpp>

namespace hsdslam::sparse {

struct OrbExtractorOptions {
  int num_features = 1000;    // total over all levels
  double scale_factor = 1.2;  // between consecutive pyramid levels
  int num_levels = 8;
  int ini_th_fast = 20;  // FAST threshold tried first in each cell
  int min_th_fast = 7;   // retried in cells where the first found nothing
  // Levels are extracted concurrently (oneTBB); the result is identical either way.
  bool parallel_levels = true;

  void Check() const;  // throws std::invalid_argument
};

class OrbExtractor {
 public:
  explicit OrbExtractor(const OrbExtractorOptions& options);

  // `gray` is CV_8UC1 (CV_8UC3/CV_8UC4 are converted from BGR/BGRA). Keypoints are in level-0
  // pixel coordinates (pt), octave = pyramid level, angle in degrees [0, 360), size =
  // 31 * scale^level, response = FAST score; descriptors: N x 32 CV_8UC1 (256-bit rBRIEF).
  // Keypoints come grouped by level (level 0 first). Throws std::invalid_argument for an empty
  // image or an unsupported type.
  void Extract(const cv::Mat& gray, std::vector<cv::KeyPoint>* keypoints,
               cv::Mat* descriptors) const;

  // The pyramid Extract() works on (unpadded level images), for callers and tests.
  std::vector<cv::Mat> BuildPyramid(const cv::Mat& gray) const;

  int NumLevels() const { return options_.num_levels; }
  const OrbExtractorOptions& Options() const { return options_; }
  const std::vector<double>& ScaleFactors() const { return scale_factors_; }     // scale^level
  const std::vector<double>& InvScaleFactors() const { return inv_scale_factors_; }
  const std::vector<double>& LevelSigma2() const { return level_sigma2_; }       // scale^(2 level)
  const std::vector<double>& InvLevelSigma2() const { return inv_level_sigma2_; }
  // Target number of features per level (geometric series summing to num_features).
  const std::vector<int>& FeaturesPerLevel() const { return features_per_level_; }

 private:
  // Detects, distributes, orients and describes the keypoints of one padded level image.
  void ExtractLevel(const cv::Mat& padded, int level, std::vector<cv::KeyPoint>* keypoints,
                    cv::Mat* descriptors) const;

  OrbExtractorOptions options_;
  std::vector<double> scale_factors_;
  std::vector<double> inv_scale_factors_;
  std::vector<double> level_sigma2_;
  std::vector<double> inv_level_sigma2_;
  std::vector<int> features_per_level_;
  std::vector<int> umax_;  // half-width of the circular orientation patch per row offset
};

// Keeps at most `target` keypoints spread over [min_x, max_x) x [min_y, max_y) by recursive
// quadtree splitting; the strongest keypoint of each final node survives. Exposed for tests.
std::vector<cv::KeyPoint> DistributeQuadtree(const std::vector<cv::KeyPoint>& keypoints,
                                             float min_x, float max_x, float min_y, float max_y,
                                             int target);

// Intensity-centroid angle in degrees [0, 360) of the circular patch of radius 15 around
// (x, y); `image` must hold 15 pixels around the point.
float IntensityCentroidAngle(const cv::Mat& image, int x, int y, const std::vector<int>& umax);
std::vector<int> CircularPatchHalfWidths(int radius);

// Hamming distance of two 32-byte (256-bit) descriptors.
int HammingDistance(const uint8_t* a, const uint8_t* b);

}  // namespace hsdslam::sparse
