#include "sparse/orb_extractor.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>
#include <stdexcept>
#include <string>

#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <tbb/parallel_for.h>

namespace hsdslam::sparse {
namespace {

constexpr int kEdge = 19;         // reflected padding of every level (descriptor reach + margin)
constexpr int kFastMargin = 3;    // FAST needs 3 pixels around a candidate
constexpr int kCellSize = 35;     // FAST is run per cell of about this many pixels
constexpr int kPatchSize = 31;    // BRIEF patch; keypoint size at level 0
constexpr int kHalfPatch = 15;    // orientation patch radius
constexpr int kDescriptorBytes = 32;

cv::Mat ToGray(const cv::Mat& image) {
  if (image.empty()) throw std::invalid_argument("OrbExtractor::Extract: empty image");
  if (image.depth() != CV_8U) {
    throw std::invalid_argument("OrbExtractor::Extract: expected an 8-bit image, got type " +
                                std::to_string(image.type()));
  }
  if (image.channels() == 1) return image;
  cv::Mat gray;
  if (image.channels() == 3) {
    cv::cvtColor(image, gray, cv::COLOR_BGR2GRAY);
  } else if (image.channels() == 4) {
    cv::cvtColor(image, gray, cv::COLOR_BGRA2GRAY);
  } else {
    throw std::invalid_argument("OrbExtractor::Extract: unsupported channel count " +
                                std::to_string(image.channels()));
  }
  return gray;
}

struct QuadNode {
  float x0, x1, y0, y1;
  std::vector<int> members;
};

bool Splittable(const QuadNode& n) {
  // Nodes below a pixel cannot separate keypoints any further (identical coordinates).
  return n.members.size() > 1 && (n.x1 - n.x0) >= 1.0f && (n.y1 - n.y0) >= 1.0f;
}

// Appends the non-empty quadrants of `node` to `out`; returns how many.
int Split(const QuadNode& node, const std::vector<cv::KeyPoint>& kps, std::vector<QuadNode>* out) {
  const float mx = 0.5f * (node.x0 + node.x1);
  const float my = 0.5f * (node.y0 + node.y1);
  QuadNode child[4] = {{node.x0, mx, node.y0, my, {}},
                       {mx, node.x1, node.y0, my, {}},
                       {node.x0, mx, my, node.y1, {}},
                       {mx, node.x1, my, node.y1, {}}};
  for (int idx : node.members) {
    const cv::Point2f& p = kps[idx].pt;
    child[(p.x >= mx ? 1 : 0) + (p.y >= my ? 2 : 0)].members.push_back(idx);
  }
  int added = 0;
  for (auto& c : child) {
    if (!c.members.empty()) {
      out->push_back(std::move(c));
      ++added;
    }
  }
  return added;
}

}  // namespace

void OrbExtractorOptions::Check() const {
  if (num_features <= 0) {
    throw std::invalid_argument("OrbExtractorOptions: num_features must be > 0, got " +
                                std::to_string(num_features));
  }
  if (!(scale_factor > 1.0) || !std::isfinite(scale_factor)) {
    throw std::invalid_argument(
        "OrbExtractorOptions: scale_factor must be a finite number > 1, got " +
        std::to_string(scale_factor));
  }
  if (num_levels < 1 || num_levels > 32) {
    throw std::invalid_argument("OrbExtractorOptions: num_levels must be in [1, 32], got " +
                                std::to_string(num_levels));
  }
  if (min_th_fast <= 0 || ini_th_fast > 255 || min_th_fast > ini_th_fast) {
    throw std::invalid_argument(
        "OrbExtractorOptions: FAST thresholds need 0 < min_th_fast <= ini_th_fast <= 255, got " +
        std::to_string(min_th_fast) + " and " + std::to_string(ini_th_fast));
  }
}

OrbExtractor::OrbExtractor(const OrbExtractorOptions& options) : options_(options) {
  options_.Check();
  const int levels = options_.num_levels;
  scale_factors_.resize(levels);
  inv_scale_factors_.resize(levels);
  level_sigma2_.resize(levels);
  inv_level_sigma2_.resize(levels);
  for (int l = 0; l < levels; ++l) {
    scale_factors_[l] = std::pow(options_.scale_factor, l);
    inv_scale_factors_[l] = 1.0 / scale_factors_[l];
    level_sigma2_[l] = scale_factors_[l] * scale_factors_[l];
    inv_level_sigma2_[l] = 1.0 / level_sigma2_[l];
  }
  // Level l gets a share proportional to its area ratio 1/s^l (a geometric series).
  const double inv_s = 1.0 / options_.scale_factor;
  double per_level = options_.num_features * (1.0 - inv_s) / (1.0 - std::pow(inv_s, levels));
  features_per_level_.assign(levels, 0);
  int assigned = 0;
  for (int l = 0; l + 1 < levels; ++l) {
    features_per_level_[l] = static_cast<int>(std::lround(per_level));
    assigned += features_per_level_[l];
    per_level *= inv_s;
  }
  features_per_level_[levels - 1] = std::max(options_.num_features - assigned, 0);
  umax_ = CircularPatchHalfWidths(kHalfPatch);
}

std::vector<int> CircularPatchHalfWidths(int radius) {
  // |u| <= umax[|v|]  <=>  u^2 + v^2 <= r^2 + r: symmetric in u and v, so a 90-degree rotation
  // maps the patch onto itself.
  std::vector<int> umax(radius + 1);
  for (int v = 0; v <= radius; ++v) {
    int u = radius;
    while (u * u + v * v > radius * radius + radius) --u;
    umax[v] = u;
  }
  return umax;
}

float IntensityCentroidAngle(const cv::Mat& image, int x, int y, const std::vector<int>& umax) {
  const int r = static_cast<int>(umax.size()) - 1;
  const int step = static_cast<int>(image.step1());
  const uint8_t* center = image.ptr<uint8_t>(y) + x;
  long m10 = 0;
  long m01 = 0;
  for (int u = -r; u <= r; ++u) m10 += u * center[u];
  // Rows +v and -v together: their sum weighs m10, their difference m01.
  for (int v = 1; v <= r; ++v) {
    long diff = 0;
    const int d = umax[v];
    for (int u = -d; u <= d; ++u) {
      const int below = center[u + v * step];
      const int above = center[u - v * step];
      diff += below - above;
      m10 += u * (below + above);
    }
    m01 += v * diff;
  }
  double angle = std::atan2(static_cast<double>(m01), static_cast<double>(m10)) * 180.0 / CV_PI;
  if (angle < 0.0) angle += 360.0;
  if (angle >= 360.0) angle -= 360.0;
  return static_cast<float>(angle);
}

std::vector<cv::KeyPoint> DistributeQuadtree(const std::vector<cv::KeyPoint>& keypoints,
                                             float min_x, float max_x, float min_y, float max_y,
                                             int target) {
  if (keypoints.empty() || target <= 0) return {};
  const float width = std::max(max_x - min_x, 1.0f);
  const float height = std::max(max_y - min_y, 1.0f);
  // Square-ish roots: one per image "height" across the width.
  const int num_roots = std::max(1, static_cast<int>(std::lround(width / height)));
  const float root_w = width / static_cast<float>(num_roots);
  std::vector<QuadNode> nodes(num_roots);
  for (int i = 0; i < num_roots; ++i) {
    nodes[i] = {min_x + i * root_w, min_x + (i + 1) * root_w, min_y, min_y + height, {}};
  }
  for (int k = 0; k < static_cast<int>(keypoints.size()); ++k) {
    const int i = std::clamp(static_cast<int>((keypoints[k].pt.x - min_x) / root_w), 0,
                             num_roots - 1);
    nodes[i].members.push_back(k);
  }
  std::erase_if(nodes, [](const QuadNode& n) { return n.members.empty(); });

  while (static_cast<int>(nodes.size()) < target) {
    int splittable = 0;
    for (const auto& n : nodes) splittable += Splittable(n) ? 1 : 0;
    if (splittable == 0) break;
    if (static_cast<int>(nodes.size()) + 3 * splittable <= target) {
      // Far from the target: split every node once.
      std::vector<QuadNode> next;
      next.reserve(nodes.size() + 3 * splittable);
      for (auto& n : nodes) {
        if (Splittable(n)) {
          Split(n, keypoints, &next);
        } else {
          next.push_back(std::move(n));
        }
      }
      nodes = std::move(next);
      continue;
    }
    // Near the target: split the most populated nodes first and stop as soon as it is reached.
    std::vector<int> order;
    for (int i = 0; i < static_cast<int>(nodes.size()); ++i) {
      if (Splittable(nodes[i])) order.push_back(i);
    }
    std::stable_sort(order.begin(), order.end(), [&](int a, int b) {
      return nodes[a].members.size() > nodes[b].members.size();
    });
    std::vector<char> replaced(nodes.size(), 0);
    std::vector<QuadNode> children;
    int count = static_cast<int>(nodes.size());
    for (int i : order) {
      count += Split(nodes[i], keypoints, &children) - 1;
      replaced[i] = 1;
      if (count >= target) break;
    }
    std::vector<QuadNode> next;
    next.reserve(count);
    for (size_t i = 0; i < nodes.size(); ++i) {
      if (!replaced[i]) next.push_back(std::move(nodes[i]));
    }
    for (auto& c : children) next.push_back(std::move(c));
    nodes = std::move(next);
  }

  std::vector<cv::KeyPoint> result;
  result.reserve(nodes.size());
  for (const auto& n : nodes) {
    int best = n.members.front();
    for (int idx : n.members) {
      if (keypoints[idx].response > keypoints[best].response) best = idx;
    }
    result.push_back(keypoints[best]);
  }
  if (static_cast<int>(result.size()) > target) {
    // The last split may overshoot by up to 3 nodes: drop the weakest.
    std::stable_sort(result.begin(), result.end(),
                     [](const cv::KeyPoint& a, const cv::KeyPoint& b) {
                       return a.response > b.response;
                     });
    result.resize(target);
  }
  return result;
}

// Bit counts by SWAR, summed over the four words before the final multiply: on the x86-64
// baseline (no POPCNT) std::popcount is a library call per word, and OpenCV's normHamming was no
// faster (bench BM_HammingDistance1000x1000).
int HammingDistance(const uint8_t* a, const uint8_t* b) {
  constexpr uint64_t k1 = 0x5555555555555555ULL, k2 = 0x3333333333333333ULL,
                     k4 = 0x0f0f0f0f0f0f0f0fULL, k8 = 0x00ff00ff00ff00ffULL;
  uint64_t lanes = 0;  // counts in 16-bit lanes
  for (int i = 0; i < kDescriptorBytes; i += 8) {
    uint64_t wa;
    uint64_t wb;
    std::memcpy(&wa, a + i, 8);
    std::memcpy(&wb, b + i, 8);
    uint64_t x = wa ^ wb;
    x = x - ((x >> 1) & k1);
    x = (x & k2) + ((x >> 2) & k2);
    x = (x + (x >> 4)) & k4;  // a count 0..8 per byte
    lanes += (x & k8) + ((x >> 8) & k8);  // 16-bit lanes, 0..16 per word, 0..64 for four
  }
  return static_cast<int>((lanes * 0x0001000100010001ULL) >> 48);
}

std::vector<cv::Mat> OrbExtractor::BuildPyramid(const cv::Mat& image) const {
  const cv::Mat gray = ToGray(image);
  std::vector<cv::Mat> levels(options_.num_levels);
  levels[0] = gray;
  for (int l = 1; l < options_.num_levels; ++l) {
    const cv::Size size(static_cast<int>(std::lround(gray.cols * inv_scale_factors_[l])),
                        static_cast<int>(std::lround(gray.rows * inv_scale_factors_[l])));
    if (size.width < 1 || size.height < 1 || levels[l - 1].empty()) break;  // tiny input
    cv::resize(levels[l - 1], levels[l], size, 0, 0, cv::INTER_LINEAR);
  }
  return levels;
}

void OrbExtractor::ExtractLevel(const cv::Mat& padded, int level,
                                std::vector<cv::KeyPoint>* keypoints, cv::Mat* descriptors) const {
  keypoints->clear();
  *descriptors = cv::Mat(0, kDescriptorBytes, CV_8UC1);
  const int cols = padded.cols - 2 * kEdge;
  const int rows = padded.rows - 2 * kEdge;
  // Detection area in unpadded level coordinates; FAST corners land 3 pixels further inside.
  const int min_border = kEdge - kFastMargin;
  const int max_border_x = cols - kEdge + kFastMargin;
  const int max_border_y = rows - kEdge + kFastMargin;
  const int width = max_border_x - min_border;
  const int height = max_border_y - min_border;
  const int target = features_per_level_[level];
  if (width <= 2 * kFastMargin || height <= 2 * kFastMargin || target <= 0) return;

  const int n_cols = std::max(1, width / kCellSize);
  const int n_rows = std::max(1, height / kCellSize);
  const int cell_w = (width + n_cols - 1) / n_cols;
  const int cell_h = (height + n_rows - 1) / n_rows;

  std::vector<cv::KeyPoint> candidates;
  candidates.reserve(static_cast<size_t>(target) * 10);
  std::vector<cv::KeyPoint> cell_kps;
  for (int i = 0; i < n_rows; ++i) {
    const int ini_y = min_border + i * cell_h;
    if (ini_y >= max_border_y - kFastMargin) continue;
    const int max_y = std::min(ini_y + cell_h + 2 * kFastMargin, max_border_y);
    for (int j = 0; j < n_cols; ++j) {
      const int ini_x = min_border + j * cell_w;
      if (ini_x >= max_border_x - kFastMargin) continue;
      const int max_x = std::min(ini_x + cell_w + 2 * kFastMargin, max_border_x);
      const cv::Mat cell = padded(cv::Rect(ini_x + kEdge, ini_y + kEdge, max_x - ini_x,
                                           max_y - ini_y));
      cell_kps.clear();
      cv::FAST(cell, cell_kps, options_.ini_th_fast, true);
      if (cell_kps.empty()) cv::FAST(cell, cell_kps, options_.min_th_fast, true);
      for (auto& kp : cell_kps) {
        // Relative to the detection area's corner.
        kp.pt.x += static_cast<float>(j * cell_w);
        kp.pt.y += static_cast<float>(i * cell_h);
        candidates.push_back(kp);
      }
    }
  }

  std::vector<cv::KeyPoint> kept =
      DistributeQuadtree(candidates, 0.0f, static_cast<float>(width), 0.0f,
                         static_cast<float>(height), target);
  if (kept.empty()) return;

  const float size = static_cast<float>(kPatchSize * scale_factors_[level]);
  for (size_t k = 0; k < kept.size(); ++k) {
    cv::KeyPoint& kp = kept[k];
    kp.pt.x += static_cast<float>(min_border);
    kp.pt.y += static_cast<float>(min_border);
    kp.octave = 0;  // for cv::ORB below, which must see a single-level image
    kp.size = size;
    kp.class_id = static_cast<int>(k);
    kp.angle = IntensityCentroidAngle(padded, static_cast<int>(kp.pt.x) + kEdge,
                                      static_cast<int>(kp.pt.y) + kEdge, umax_);
    kp.pt.x += static_cast<float>(kEdge);  // padded coordinates for cv::ORB
    kp.pt.y += static_cast<float>(kEdge);
  }

  // OpenCV's ORB descriptor = ORB's learned 31x31 test pattern steered by kp.angle, evaluated
  // on the 7x7 sigma-2 Gaussian-blurred image (reflect-101 border); with one level and provided
  // keypoints it neither moves nor re-orients them. Its edge filter must not drop any: ours
  // lie at least kEdge pixels inside the unpadded image.
  const auto orb = cv::ORB::create(static_cast<int>(kept.size()), 1.2f, 1, kEdge, 0, 2,
                                   cv::ORB::HARRIS_SCORE, kPatchSize, options_.ini_th_fast);
  std::vector<cv::KeyPoint> described = kept;
  cv::Mat desc;
  orb->compute(padded, described, desc);
  if (desc.rows != static_cast<int>(described.size())) {
    throw std::logic_error("OrbExtractor: descriptor count does not match keypoint count");
  }
  // Restore our order and attributes by the index we stored in class_id.
  std::vector<int> row_of(kept.size(), -1);
  for (size_t r = 0; r < described.size(); ++r) {
    const int id = described[r].class_id;
    if (id >= 0 && id < static_cast<int>(kept.size())) row_of[id] = static_cast<int>(r);
  }
  keypoints->reserve(kept.size());
  cv::Mat out(0, kDescriptorBytes, CV_8UC1);
  for (size_t k = 0; k < kept.size(); ++k) {
    if (row_of[k] < 0) continue;  // not expected; kept consistent rather than misaligned
    cv::KeyPoint kp = kept[k];
    kp.pt.x -= static_cast<float>(kEdge);
    kp.pt.y -= static_cast<float>(kEdge);
    kp.octave = level;
    kp.class_id = -1;
    keypoints->push_back(kp);
    out.push_back(desc.row(row_of[k]));
  }
  *descriptors = out;
}

void OrbExtractor::Extract(const cv::Mat& image, std::vector<cv::KeyPoint>* keypoints,
                           cv::Mat* descriptors) const {
  if (keypoints == nullptr || descriptors == nullptr) {
    throw std::invalid_argument("OrbExtractor::Extract: null output");
  }
  const std::vector<cv::Mat> pyramid = BuildPyramid(image);
  const int levels = options_.num_levels;
  std::vector<std::vector<cv::KeyPoint>> level_kps(levels);
  std::vector<cv::Mat> level_desc(levels);
  auto run_level = [&](int l) {
    if (pyramid[l].empty()) return;
    cv::Mat padded;
    cv::copyMakeBorder(pyramid[l], padded, kEdge, kEdge, kEdge, kEdge, cv::BORDER_REFLECT_101);
    ExtractLevel(padded, l, &level_kps[l], &level_desc[l]);
  };
  if (options_.parallel_levels) {
    tbb::parallel_for(0, levels, run_level);
  } else {
    for (int l = 0; l < levels; ++l) run_level(l);
  }

  size_t total = 0;
  for (const auto& k : level_kps) total += k.size();
  keypoints->clear();
  keypoints->reserve(total);
  *descriptors = cv::Mat(static_cast<int>(total), kDescriptorBytes, CV_8UC1);
  int row = 0;
  for (int l = 0; l < levels; ++l) {
    const float s = static_cast<float>(scale_factors_[l]);
    for (size_t k = 0; k < level_kps[l].size(); ++k) {
      cv::KeyPoint kp = level_kps[l][k];
      kp.pt *= s;
      keypoints->push_back(kp);
      level_desc[l].row(static_cast<int>(k)).copyTo(descriptors->row(row++));
    }
  }
}

}  // namespace hsdslam::sparse
