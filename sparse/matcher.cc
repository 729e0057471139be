#include "sparse/matcher.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include "sparse/orb_extractor.h"

namespace hsdslam::sparse {

int DescriptorDistance(const cv::Mat& a, const uint8_t* b) {
  return HammingDistance(a.ptr<uint8_t>(), b);
}

int RotationBin(double angle_difference_deg) {
  double rot = std::fmod(angle_difference_deg, 360.0);
  if (rot < 0) rot += 360.0;
  int bin = static_cast<int>(rot * kHistogramBins / 360.0);
  return std::clamp(bin, 0, kHistogramBins - 1);
}

std::array<int, 3> ThreeLargestBins(const std::vector<std::vector<int>>& histogram) {
  std::array<size_t, 3> best_count = {0, 0, 0};
  std::array<int, 3> best = {-1, -1, -1};
  for (size_t i = 0; i < histogram.size(); ++i) {
    const size_t s = histogram[i].size();
    if (s > best_count[0]) {
      best_count = {s, best_count[0], best_count[1]};
      best = {static_cast<int>(i), best[0], best[1]};
    } else if (s > best_count[1]) {
      best_count = {best_count[0], s, best_count[1]};
      best = {best[0], static_cast<int>(i), best[1]};
    } else if (s > best_count[2]) {
      best_count[2] = s;
      best[2] = static_cast<int>(i);
    }
  }
  for (int k = 1; k < 3; ++k) {
    if (static_cast<double>(best_count[k]) < 0.1 * static_cast<double>(best_count[0])) best[k] = -1;
  }
  return best;
}

namespace {

// Clears the matches whose rotation bin is not among the three dominant ones.
template <typename ClearFn>
int FilterByOrientation(const std::vector<std::vector<int>>& histogram, ClearFn clear) {
  const auto keep = ThreeLargestBins(histogram);
  int removed = 0;
  for (int b = 0; b < static_cast<int>(histogram.size()); ++b) {
    if (b == keep[0] || b == keep[1] || b == keep[2]) continue;
    for (int idx : histogram[b]) {
      clear(idx);
      ++removed;
    }
  }
  return removed;
}

}  // namespace

int Matcher::SearchByProjection(Frame& current, const Frame& last, double th) const {
  const Features& cf = current.features();
  const Calibration& c = *cf.calib;
  std::vector<std::vector<int>> histogram(kHistogramBins);
  int n = 0;
  const geometry::SE3& T_cw = *current.T_cam_world;
  const geometry::SE3& T_lw = *last.T_cam_world;
  // Camera motion along the optical axis decides which octaves can match.
  const Eigen::Vector3d t_lc = T_lw * T_cw.Inverse().Translation();
  const bool forward = t_lc.z() > c.baseline;
  const bool backward = -t_lc.z() > c.baseline;
  const Features& lf = last.features();
  for (size_t i = 0; i < last.N(); ++i) {
    const auto& mp = last.map_points[i];
    if (!mp || mp->bad() || last.outlier[i]) continue;
    const Eigen::Vector3d p = T_cw * mp->position();
    if (p.z() <= 0) continue;
    const Eigen::Vector2d uv = c.Project(p);
    if (!c.InImage(uv.x(), uv.y())) continue;
    const int last_octave = lf.keys_un[i].octave;
    const double radius = th * c.scale_factors[last_octave];
    std::vector<int> idxs;
    if (forward) {
      idxs = cf.FeaturesInArea(uv.x(), uv.y(), radius, last_octave);
    } else if (backward) {
      idxs = cf.FeaturesInArea(uv.x(), uv.y(), radius, 0, last_octave);
    } else {
      idxs =
          cf.FeaturesInArea(uv.x(), uv.y(), radius, std::max(0, last_octave - 1), last_octave + 1);
    }
    if (idxs.empty() || mp->descriptor().empty()) continue;
    int best = std::numeric_limits<int>::max(), best_idx = -1;
    for (int j : idxs) {
      if (const auto& m = current.map_points[j]; m && m->NumObservations() > 0) continue;
      if (cf.u_right[j] > 0) {
        const double ur_pred = uv.x() - c.bf / p.z();
        if (std::abs(ur_pred - cf.u_right[j]) > radius) continue;
      }
      const int d = DescriptorDistance(mp->descriptor(), cf.Descriptor(j));
      if (d < best) {
        best = d;
        best_idx = j;
      }
    }
    if (best_idx >= 0 && best <= kThHigh) {
      current.map_points[best_idx] = mp;
      ++n;
      if (check_orientation_) {
        histogram[RotationBin(lf.keys_un[i].angle - cf.keys_un[best_idx].angle)].push_back(
            best_idx);
      }
    }
  }
  if (check_orientation_) {
    n -= FilterByOrientation(histogram, [&](int idx) { current.map_points[idx] = nullptr; });
  }
  return n;
}

int Matcher::SearchByProjection(Frame& frame, const std::vector<ProjectionCandidate>& candidates,
                                double th) const {
  const Features& f = frame.features();
  const Calibration& c = *f.calib;
  int n = 0;
  for (const auto& cand : candidates) {
    const auto& mp = cand.point;
    if (!mp || mp->bad() || mp->descriptor().empty()) continue;
    const double r = th * (cand.view_cos > 0.998 ? 2.5 : 4.0) * c.scale_factors[cand.level];
    const auto idxs = f.FeaturesInArea(cand.u, cand.v, r, cand.level - 1, cand.level);
    int best = std::numeric_limits<int>::max(), second = best, best_level = -1, second_level = -1;
    int best_idx = -1;
    for (int j : idxs) {
      if (const auto& m = frame.map_points[j]; m && m->NumObservations() > 0) continue;
      if (f.u_right[j] > 0 && std::abs(cand.u_right - f.u_right[j]) > r) continue;
      const int d = DescriptorDistance(mp->descriptor(), f.Descriptor(j));
      if (d < best) {
        second = best;
        second_level = best_level;
        best = d;
        best_level = f.keys_un[j].octave;
        best_idx = j;
      } else if (d < second) {
        second = d;
        second_level = f.keys_un[j].octave;
      }
    }
    if (best_idx < 0 || best > kThHigh) continue;
    if (best_level == second_level && best > nn_ratio_ * second) continue;
    frame.map_points[best_idx] = mp;
    ++n;
  }
  return n;
}

int Matcher::SearchByProjection(Frame& frame, const KeyFrame& kf,
                                const std::set<std::shared_ptr<MapPoint>>& already_found, double th,
                                int max_distance) const {
  const Features& f = frame.features();
  const Calibration& c = *f.calib;
  const geometry::SE3& T_cw = *frame.T_cam_world;
  const Eigen::Vector3d center = T_cw.Inverse().Translation();
  std::vector<std::vector<int>> histogram(kHistogramBins);
  int n = 0;
  for (size_t i = 0; i < kf.N(); ++i) {
    const auto& mp = kf.map_point(i);
    if (!mp || mp->bad() || already_found.count(mp) != 0 || mp->descriptor().empty()) continue;
    const Eigen::Vector3d p = T_cw * mp->position();
    if (p.z() <= 0) continue;
    const Eigen::Vector2d uv = c.Project(p);
    if (!c.InImage(uv.x(), uv.y())) continue;
    const double dist = (mp->position() - center).norm();
    if (dist < mp->min_distance() || dist > mp->max_distance()) continue;
    const int level = mp->PredictScale(dist, c);
    const double r = th * c.scale_factors[level];
    const auto idxs = f.FeaturesInArea(uv.x(), uv.y(), r, std::max(0, level - 1), level + 1);
    int best = std::numeric_limits<int>::max(), best_idx = -1;
    for (int j : idxs) {
      if (frame.map_points[j]) continue;
      const int d = DescriptorDistance(mp->descriptor(), f.Descriptor(j));
      if (d < best) {
        best = d;
        best_idx = j;
      }
    }
    if (best_idx >= 0 && best <= max_distance) {
      frame.map_points[best_idx] = mp;
      ++n;
      if (check_orientation_) {
        histogram[RotationBin(kf.features().keys_un[i].angle - f.keys_un[best_idx].angle)]
            .push_back(best_idx);
      }
    }
  }
  if (check_orientation_) {
    n -= FilterByOrientation(histogram, [&](int idx) { frame.map_points[idx] = nullptr; });
  }
  return n;
}

int Matcher::SearchByBoW(const KeyFrame& kf, const Frame& frame,
                         std::vector<std::shared_ptr<MapPoint>>* matches) const {
  const Features& kff = kf.features();
  const Features& f = frame.features();
  matches->assign(frame.N(), nullptr);
  std::vector<std::vector<int>> histogram(kHistogramBins);
  int n = 0;
  auto kit = kff.feature_vector.begin();
  auto fit = f.feature_vector.begin();
  while (kit != kff.feature_vector.end() && fit != f.feature_vector.end()) {
    if (kit->first < fit->first) {
      kit = kff.feature_vector.lower_bound(fit->first);
      continue;
    }
    if (fit->first < kit->first) {
      fit = f.feature_vector.lower_bound(kit->first);
      continue;
    }
    for (int i_kf : kit->second) {
      const auto& mp = kf.map_point(i_kf);
      if (!mp || mp->bad()) continue;
      const uint8_t* d_kf = kff.Descriptor(i_kf);
      int best = std::numeric_limits<int>::max(), second = best, best_idx = -1;
      for (int i_f : fit->second) {
        if ((*matches)[i_f]) continue;
        const int d = HammingDistance(d_kf, f.Descriptor(i_f));
        if (d < best) {
          second = best;
          best = d;
          best_idx = i_f;
        } else if (d < second) {
          second = d;
        }
      }
      if (best_idx >= 0 && best <= kThLow && best < nn_ratio_ * second) {
        (*matches)[best_idx] = mp;
        ++n;
        if (check_orientation_) {
          histogram[RotationBin(kff.keys_un[i_kf].angle - f.keys_un[best_idx].angle)].push_back(
              best_idx);
        }
      }
    }
    ++kit;
    ++fit;
  }
  if (check_orientation_) {
    n -= FilterByOrientation(histogram, [&](int idx) { (*matches)[idx] = nullptr; });
  }
  return n;
}

int Matcher::SearchForTriangulation(const KeyFrame& kf1, const KeyFrame& kf2,
                                    std::vector<std::pair<int, int>>* pairs) const {
  const Features& f1 = kf1.features();
  const Features& f2 = kf2.features();
  const Calibration& c = *f1.calib;
  // Fundamental matrix from kf2 to kf1 in undistorted pixels: x1^T F12 x2 = 0.
  const geometry::SE3 T_12 = kf1.T_cam_world() * kf2.T_world_cam();
  const Eigen::Matrix3d R12 = T_12.RotationMatrix();
  const Eigen::Vector3d t12 = T_12.Translation();
  const Eigen::Matrix3d K = c.camera.K();
  const Eigen::Matrix3d Kinv = K.inverse();
  const Eigen::Matrix3d F12 = Kinv.transpose() * geometry::Hat(t12) * R12 * Kinv;
  // Epipole of kf1's centre in kf2.
  const Eigen::Vector3d c1_in_2 = kf2.T_cam_world() * kf1.CameraCenter();
  const double ex = c.fx * c1_in_2.x() / c1_in_2.z() + c.cx;
  const double ey = c.fy * c1_in_2.y() / c1_in_2.z() + c.cy;

  pairs->clear();
  std::vector<int> matched2(kf2.N(), -1);
  std::vector<int> match1(kf1.N(), -1);
  std::vector<std::vector<int>> histogram(kHistogramBins);
  auto it1 = f1.feature_vector.begin();
  auto it2 = f2.feature_vector.begin();
  while (it1 != f1.feature_vector.end() && it2 != f2.feature_vector.end()) {
    if (it1->first < it2->first) {
      it1 = f1.feature_vector.lower_bound(it2->first);
      continue;
    }
    if (it2->first < it1->first) {
      it2 = f2.feature_vector.lower_bound(it1->first);
      continue;
    }
    for (int i1 : it1->second) {
      if (kf1.map_point(i1)) continue;
      const bool stereo1 = f1.u_right[i1] >= 0;
      const cv::KeyPoint& kp1 = f1.keys_un[i1];
      const Eigen::Vector3d x1(kp1.pt.x, kp1.pt.y, 1.0);
      const Eigen::Vector3d line = F12.transpose() * x1;  // epipolar line in kf2
      int best = kThLow + 1, best_i2 = -1;
      for (int i2 : it2->second) {
        if (kf2.map_point(i2) || matched2[i2] >= 0) continue;
        const bool stereo2 = f2.u_right[i2] >= 0;
        const int d = HammingDistance(f1.Descriptor(i1), f2.Descriptor(i2));
        if (d > kThLow || d >= best) continue;
        const cv::KeyPoint& kp2 = f2.keys_un[i2];
        if (!stereo1 && !stereo2) {
          const double dx = ex - kp2.pt.x, dy = ey - kp2.pt.y;
          if (dx * dx + dy * dy < 100 * c.scale_factors[kp2.octave]) continue;
        }
        const double num = line.x() * kp2.pt.x + line.y() * kp2.pt.y + line.z();
        const double den = line.x() * line.x() + line.y() * line.y();
        if (den <= 0) continue;
        if (num * num / den >= 3.84 * c.level_sigma2[kp2.octave]) continue;
        best = d;
        best_i2 = i2;
      }
      if (best_i2 >= 0) {
        matched2[best_i2] = i1;
        match1[i1] = best_i2;
        if (check_orientation_) {
          histogram[RotationBin(kp1.angle - f2.keys_un[best_i2].angle)].push_back(i1);
        }
      }
    }
    ++it1;
    ++it2;
  }
  if (check_orientation_) {
    FilterByOrientation(histogram, [&](int i1) { match1[i1] = -1; });
  }
  for (size_t i1 = 0; i1 < match1.size(); ++i1) {
    if (match1[i1] >= 0) pairs->emplace_back(static_cast<int>(i1), match1[i1]);
  }
  return static_cast<int>(pairs->size());
}

int Matcher::Fuse(const std::shared_ptr<KeyFrame>& kf,
                  const std::vector<std::shared_ptr<MapPoint>>& points, Map& map, double th) const {
  const Features& f = kf->features();
  const Calibration& c = *f.calib;
  const geometry::SE3& T_cw = kf->T_cam_world();
  const Eigen::Vector3d center = kf->CameraCenter();
  int n = 0;
  for (const auto& mp : points) {
    if (!mp || mp->bad() || mp->observations().count(kf->id()) != 0) continue;
    if (mp->descriptor().empty()) continue;
    const Eigen::Vector3d p = T_cw * mp->position();
    if (p.z() <= 0) continue;
    const Eigen::Vector2d uv = c.Project(p);
    if (!c.InImage(uv.x(), uv.y())) continue;
    const double ur = uv.x() - c.bf / p.z();
    const Eigen::Vector3d po = mp->position() - center;
    const double dist = po.norm();
    if (dist < mp->min_distance() || dist > mp->max_distance()) continue;
    if (po.dot(mp->normal()) < 0.5 * dist) continue;
    const int level = mp->PredictScale(dist, c);
    const double r = th * c.scale_factors[level];
    const auto idxs = f.FeaturesInArea(uv.x(), uv.y(), r);
    int best = std::numeric_limits<int>::max(), best_idx = -1;
    for (int j : idxs) {
      const cv::KeyPoint& kp = f.keys_un[j];
      if (kp.octave < level - 1 || kp.octave > level) continue;
      const double eu = uv.x() - kp.pt.x, ev = uv.y() - kp.pt.y;
      double e2 = eu * eu + ev * ev;
      double th_chi2 = 5.99;
      if (f.u_right[j] >= 0) {
        const double er = ur - f.u_right[j];
        e2 += er * er;
        th_chi2 = 7.8;
      }
      if (e2 * c.inv_level_sigma2[kp.octave] > th_chi2) continue;
      const int d = DescriptorDistance(mp->descriptor(), f.Descriptor(j));
      if (d < best) {
        best = d;
        best_idx = j;
      }
    }
    if (best_idx < 0 || best > kThLow) continue;
    if (auto existing = kf->map_point(best_idx)) {
      if (!existing->bad()) {
        // Keep the better-observed point of the two duplicates.
        if (existing->NumObservations() > mp->NumObservations()) {
          map.Replace(mp, existing);
        } else {
          map.Replace(existing, mp);
        }
      }
    } else {
      map.AddObservation(mp, kf, best_idx);
    }
    ++n;
  }
  return n;
}

}  // namespace hsdslam::sparse
