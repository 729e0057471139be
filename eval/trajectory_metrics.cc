#include "eval/trajectory_metrics.h"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <sstream>
#include <stdexcept>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "geometry/umeyama.h"

namespace hsdslam::eval {

namespace {

using geometry::Mat3;
using geometry::SE3;
using geometry::Vec3;

constexpr double kRadToDeg = 180.0 / std::numbers::pi;

// The devkit's angle: arccos of the clamped trace term of the rotation matrix.
double RotationAngleRad(const SE3& T) {
  const Mat3 R = T.RotationMatrix();
  const double d = 0.5 * (R.trace() - 1.0);
  return std::acos(std::clamp(d, -1.0, 1.0));
}

SE3 ScaledTranslation(const SE3& T, double scale) {
  return SE3(T.Rotation(), scale * T.Translation());
}

std::vector<double> PathDistances(const std::vector<SE3>& poses) {
  std::vector<double> dist(poses.size(), 0.0);
  for (size_t i = 1; i < poses.size(); ++i) {
    dist[i] = dist[i - 1] + (poses[i].Translation() - poses[i - 1].Translation()).norm();
  }
  return dist;
}

}  // namespace

Alignment ParseAlignment(const std::string& name) {
  if (name == "none") return Alignment::kNone;
  if (name == "se3") return Alignment::kSE3;
  if (name == "sim3") return Alignment::kSim3;
  throw std::invalid_argument("unknown alignment '" + name + "' (use none, se3 or sim3)");
}

std::string AlignmentName(Alignment alignment) {
  switch (alignment) {
    case Alignment::kNone:
      return "none";
    case Alignment::kSE3:
      return "se3";
    case Alignment::kSim3:
      return "sim3";
  }
  return "unknown";
}

void TrajectoryEvalOptions::Check() const {
  if (!(max_dt >= 0.0) || !std::isfinite(max_dt)) {
    throw std::invalid_argument("TrajectoryEvalOptions: max_dt must be finite and >= 0, got " +
                                std::to_string(max_dt));
  }
  if (rpe_delta < 1) {
    throw std::invalid_argument("TrajectoryEvalOptions: rpe_delta must be >= 1, got " +
                                std::to_string(rpe_delta));
  }
  if (kitti_step < 1) {
    throw std::invalid_argument("TrajectoryEvalOptions: kitti_step must be >= 1, got " +
                                std::to_string(kitti_step));
  }
  for (double len : kitti_lengths_m) {
    if (!(len > 0.0) || !std::isfinite(len)) {
      throw std::invalid_argument("TrajectoryEvalOptions: KITTI lengths must be positive");
    }
  }
}

AssociatedPoses AssociateByIndex(const io::Trajectory& gt, const io::Trajectory& est) {
  if (gt.size() != est.size()) {
    throw std::invalid_argument("index association needs equal lengths: ground truth has " +
                                std::to_string(gt.size()) + " poses, estimate " +
                                std::to_string(est.size()));
  }
  AssociatedPoses out;
  out.gt = gt.poses;
  out.est = est.poses;
  out.stamps = gt.stamps.size() == gt.size() ? gt.stamps : std::vector<double>(gt.size(), 0.0);
  out.gt_index.resize(gt.size());
  out.est_index.resize(gt.size());
  for (size_t i = 0; i < gt.size(); ++i) out.gt_index[i] = out.est_index[i] = i;
  return out;
}

AssociatedPoses AssociateByTimestamp(const io::Trajectory& gt, const io::Trajectory& est,
                                     double max_dt) {
  if (gt.stamps.size() != gt.size() || est.stamps.size() != est.size()) {
    throw std::invalid_argument("timestamp association: a trajectory lacks stamps");
  }
  const bool gt_is_short = gt.size() <= est.size();
  const std::vector<double>& shorter = gt_is_short ? gt.stamps : est.stamps;
  const std::vector<double>& longer = gt_is_short ? est.stamps : gt.stamps;
  AssociatedPoses out;
  for (size_t i = 0; i < shorter.size(); ++i) {
    if (longer.empty()) break;
    // Nearest neighbour in the sorted longer list: the first stamp >= t or the one before it.
    const auto it = std::lower_bound(longer.begin(), longer.end(), shorter[i]);
    size_t j = static_cast<size_t>(it - longer.begin());
    if (j == longer.size() ||
        (j > 0 && std::abs(longer[j - 1] - shorter[i]) <= std::abs(longer[j] - shorter[i]))) {
      j = j == 0 ? 0 : j - 1;
    }
    if (std::abs(longer[j] - shorter[i]) > max_dt) continue;
    const size_t gi = gt_is_short ? i : j;
    const size_t ei = gt_is_short ? j : i;
    out.gt.push_back(gt.poses[gi]);
    out.est.push_back(est.poses[ei]);
    out.stamps.push_back(gt.stamps[gi]);
    out.gt_index.push_back(gi);
    out.est_index.push_back(ei);
  }
  return out;
}

ErrorStats ComputeStats(std::vector<double> values) {
  if (values.empty()) throw std::invalid_argument("ComputeStats: no values");
  ErrorStats s;
  s.count = values.size();
  double sum = 0.0;
  double sum_sq = 0.0;
  for (double v : values) {
    sum += v;
    sum_sq += v * v;
  }
  const double n = static_cast<double>(values.size());
  s.mean = sum / n;
  s.rmse = std::sqrt(sum_sq / n);
  std::sort(values.begin(), values.end());
  s.min = values.front();
  s.max = values.back();
  const size_t mid = values.size() / 2;
  s.median = values.size() % 2 == 1 ? values[mid] : 0.5 * (values[mid - 1] + values[mid]);
  return s;
}

AteResult ComputeAte(const AssociatedPoses& poses, Alignment alignment) {
  if (poses.size() == 0) throw std::invalid_argument("ATE: no associated poses");
  std::vector<Vec3> est_pos(poses.size());
  std::vector<Vec3> gt_pos(poses.size());
  for (size_t i = 0; i < poses.size(); ++i) {
    est_pos[i] = poses.est[i].Translation();
    gt_pos[i] = poses.gt[i].Translation();
  }
  AteResult result;
  result.alignment = alignment;
  if (alignment != Alignment::kNone) {
    result.T_gt_est =
        geometry::UmeyamaAlign(est_pos, gt_pos, alignment == Alignment::kSim3).T_dst_src;
  }
  result.errors.resize(poses.size());
  result.aligned_est_positions.resize(poses.size());
  for (size_t i = 0; i < poses.size(); ++i) {
    result.aligned_est_positions[i] = result.T_gt_est * est_pos[i];
    result.errors[i] = (gt_pos[i] - result.aligned_est_positions[i]).norm();
  }
  result.stats = ComputeStats(result.errors);
  return result;
}

RpeResult ComputeRpe(const AssociatedPoses& poses, int delta, double scale) {
  if (delta < 1) throw std::invalid_argument("RPE: delta must be >= 1");
  const size_t d = static_cast<size_t>(delta);
  if (poses.size() <= d) {
    throw std::invalid_argument("RPE: " + std::to_string(poses.size()) +
                                " associated poses are too few for delta " +
                                std::to_string(delta));
  }
  std::vector<double> trans;
  std::vector<double> rot;
  trans.reserve(poses.size() - d);
  rot.reserve(poses.size() - d);
  for (size_t i = 0; i + d < poses.size(); ++i) {
    const SE3 gt_rel = poses.gt[i].Inverse() * poses.gt[i + d];
    const SE3 est_rel = ScaledTranslation(poses.est[i].Inverse() * poses.est[i + d], scale);
    const SE3 E = gt_rel.Inverse() * est_rel;
    trans.push_back(E.Translation().norm());
    rot.push_back(RotationAngleRad(E) * kRadToDeg);
  }
  RpeResult result;
  result.delta = delta;
  result.trans_m = ComputeStats(std::move(trans));
  result.rot_deg = ComputeStats(std::move(rot));
  return result;
}

KittiResult ComputeKittiRelative(const AssociatedPoses& poses, int step,
                                 const std::vector<double>& lengths_m, double scale) {
  if (step < 1) throw std::invalid_argument("KITTI metrics: step must be >= 1");
  KittiResult result;
  const std::vector<double> dist = PathDistances(poses.gt);
  result.gt_path_length_m = dist.empty() ? 0.0 : dist.back();
  double sum_t = 0.0;
  double sum_r = 0.0;
  for (double len : lengths_m) {
    KittiLengthResult per;
    per.length_m = len;
    double len_t = 0.0;
    double len_r = 0.0;
    for (size_t first = 0; first < poses.size(); first += static_cast<size_t>(step)) {
      // dist is non-decreasing, so the first frame beyond dist[first] + len is an upper bound.
      const auto it = std::upper_bound(dist.begin(), dist.end(), dist[first] + len);
      if (it == dist.end()) continue;
      const size_t last = static_cast<size_t>(it - dist.begin());
      const SE3 gt_rel = poses.gt[first].Inverse() * poses.gt[last];
      const SE3 est_rel =
          ScaledTranslation(poses.est[first].Inverse() * poses.est[last], scale);
      const SE3 E = est_rel.Inverse() * gt_rel;
      len_t += E.Translation().norm() / len;
      len_r += RotationAngleRad(E) / len;
      ++per.pairs;
    }
    if (per.pairs == 0) continue;
    const double n = static_cast<double>(per.pairs);
    per.t_rel_percent = 100.0 * len_t / n;
    per.r_rel_deg_per_100m = 100.0 * kRadToDeg * len_r / n;
    result.per_length.push_back(per);
    result.pairs += per.pairs;
    sum_t += len_t;
    sum_r += len_r;
  }
  if (result.pairs > 0) {
    const double n = static_cast<double>(result.pairs);
    result.t_rel_percent = 100.0 * sum_t / n;
    result.r_rel_deg_per_100m = 100.0 * kRadToDeg * sum_r / n;
  } else {
    const double shortest =
        lengths_m.empty() ? 0.0 : *std::min_element(lengths_m.begin(), lengths_m.end());
    result.note = fmt::format(
        "no KITTI t_rel/r_rel: the ground-truth path ({:.1f} m) is not longer than the shortest "
        "subsequence length ({:.0f} m)",
        result.gt_path_length_m, shortest);
  }
  return result;
}

TrajectoryEvaluation EvaluateTrajectory(const io::Trajectory& gt, const io::Trajectory& est,
                                        const TrajectoryEvalOptions& options) {
  options.Check();
  if (gt.empty()) throw std::invalid_argument("the ground-truth trajectory is empty");
  if (est.empty()) throw std::invalid_argument("the estimated trajectory is empty");
  TrajectoryEvaluation ev;
  ev.gt_poses = gt.size();
  ev.est_poses = est.size();
  ev.association = options.association;
  const AssociatedPoses poses = options.association == Association::kByIndex
                                    ? AssociateByIndex(gt, est)
                                    : AssociateByTimestamp(gt, est, options.max_dt);
  ev.pairs = poses.size();
  const size_t needed = std::max<size_t>(3, static_cast<size_t>(options.rpe_delta) + 1);
  if (poses.size() < needed) {
    throw std::invalid_argument(fmt::format(
        "only {} of {} estimated poses associate with the {} ground-truth poses{} ({} needed)",
        poses.size(), est.size(), gt.size(),
        options.association == Association::kByTimestamp
            ? fmt::format(" within |dt| <= {} s", options.max_dt)
            : std::string(),
        needed));
  }
  ev.ate = ComputeAte(poses, options.alignment);
  const double scale = ev.ate.T_gt_est.Scale();
  ev.rpe = ComputeRpe(poses, options.rpe_delta, scale);
  ev.kitti = ComputeKittiRelative(poses, options.kitti_step, options.kitti_lengths_m, scale);
  ev.gt_distance_m = PathDistances(poses.gt);
  for (const SE3& T : poses.gt) ev.gt_positions.push_back(T.Translation());
  return ev;
}

FileFormat ParseFileFormat(const std::string& name) {
  if (name == "auto") return FileFormat::kAuto;
  if (name == "kitti") return FileFormat::kKitti;
  if (name == "tum") return FileFormat::kTum;
  throw std::invalid_argument("unknown trajectory format '" + name + "' (use auto, kitti or tum)");
}

TrajectoryFiles ReadTrajectoryFiles(const std::filesystem::path& gt_file,
                                    const std::filesystem::path& est_file, FileFormat format) {
  TrajectoryFiles files;
  if (format == FileFormat::kKitti) {
    files.gt = io::ReadKittiTrajectory(gt_file);
    files.est = io::ReadKittiTrajectory(est_file);
    files.association = Association::kByIndex;
    return files;
  }
  if (format == FileFormat::kTum) {
    files.gt = io::ReadTumTrajectory(gt_file);
    files.est = io::ReadTumTrajectory(est_file);
    files.association = Association::kByTimestamp;
    return files;
  }
  io::TrajectoryFormat gt_format = io::TrajectoryFormat::kKitti;
  io::TrajectoryFormat est_format = io::TrajectoryFormat::kKitti;
  files.gt = io::ReadTrajectory(gt_file, &gt_format);
  files.est = io::ReadTrajectory(est_file, &est_format);
  if (gt_format == io::TrajectoryFormat::kKitti && est_format == io::TrajectoryFormat::kKitti) {
    files.association = Association::kByIndex;
  } else {
    files.association = Association::kByTimestamp;
    if (gt_format != est_format) {
      auto name = [](io::TrajectoryFormat f) {
        return f == io::TrajectoryFormat::kKitti ? "KITTI" : "TUM";
      };
      files.note = fmt::format(
          "the ground truth is {} and the estimate {}; associating by timestamp (KITTI files "
          "without a time column count frames at 10 Hz)",
          name(gt_format), name(est_format));
    }
  }
  return files;
}

nlohmann::json ToJson(const TrajectoryEvaluation& ev) {
  using nlohmann::json;
  auto stats = [](const ErrorStats& s) {
    return json{{"rmse", s.rmse}, {"mean", s.mean}, {"median", s.median},
                {"max", s.max},   {"min", s.min},   {"count", s.count}};
  };
  json j;
  j["association"] = ev.association == Association::kByIndex ? "index" : "timestamp";
  j["poses_gt"] = ev.gt_poses;
  j["poses_est"] = ev.est_poses;
  j["pairs"] = ev.pairs;
  const geometry::Sim3& T = ev.ate.T_gt_est;
  const Eigen::Quaterniond& q = T.Rotation().Quaternion();
  j["align"] = {{"method", AlignmentName(ev.ate.alignment)},
                {"scale", T.Scale()},
                {"translation", {T.Translation().x(), T.Translation().y(), T.Translation().z()}},
                {"quaternion_xyzw", {q.x(), q.y(), q.z(), q.w()}}};
  j["ate"] = stats(ev.ate.stats);
  j["rpe"] = {{"delta_frames", ev.rpe.delta},
              {"pairs", ev.rpe.trans_m.count},
              {"trans_rmse", ev.rpe.trans_m.rmse},
              {"trans_mean", ev.rpe.trans_m.mean},
              {"trans_median", ev.rpe.trans_m.median},
              {"trans_max", ev.rpe.trans_m.max},
              {"rot_rmse_deg", ev.rpe.rot_deg.rmse},
              {"rot_mean_deg", ev.rpe.rot_deg.mean},
              {"rot_max_deg", ev.rpe.rot_deg.max}};
  json kitti;
  kitti["gt_path_length_m"] = ev.kitti.gt_path_length_m;
  kitti["pairs"] = ev.kitti.pairs;
  kitti["t_rel"] = ev.kitti.t_rel_percent ? json(*ev.kitti.t_rel_percent) : json(nullptr);
  kitti["r_rel"] =
      ev.kitti.r_rel_deg_per_100m ? json(*ev.kitti.r_rel_deg_per_100m) : json(nullptr);
  kitti["t_rel_unit"] = "%";
  kitti["r_rel_unit"] = "deg/100m";
  kitti["per_length"] = json::array();
  for (const KittiLengthResult& p : ev.kitti.per_length) {
    kitti["per_length"].push_back({{"length_m", p.length_m},
                                   {"t_rel", p.t_rel_percent},
                                   {"r_rel", p.r_rel_deg_per_100m},
                                   {"pairs", p.pairs}});
  }
  if (!ev.kitti.note.empty()) kitti["note"] = ev.kitti.note;
  j["kitti"] = kitti;
  return j;
}

std::string FormatTable(const TrajectoryEvaluation& ev) {
  std::ostringstream out;
  out << fmt::format("poses: ground truth {}, estimate {}, associated {} (by {})\n", ev.gt_poses,
                     ev.est_poses, ev.pairs,
                     ev.association == Association::kByIndex ? "index" : "timestamp");
  out << fmt::format("alignment: {}", AlignmentName(ev.ate.alignment));
  if (ev.ate.alignment == Alignment::kSim3) {
    out << fmt::format(" (scale {:.6f})", ev.ate.T_gt_est.Scale());
  }
  out << "\n\n";
  const ErrorStats& a = ev.ate.stats;
  out << fmt::format("{:<28}{:>12}{:>12}{:>12}{:>12}\n", "metric", "rmse", "mean", "median",
                     "max");
  out << fmt::format("{:<28}{:>12.6f}{:>12.6f}{:>12.6f}{:>12.6f}\n", "ATE [m]", a.rmse, a.mean,
                     a.median, a.max);
  const ErrorStats& rt = ev.rpe.trans_m;
  const ErrorStats& rr = ev.rpe.rot_deg;
  out << fmt::format("{:<28}{:>12.6f}{:>12.6f}{:>12.6f}{:>12.6f}\n",
                     fmt::format("RPE trans [m] (d={})", ev.rpe.delta), rt.rmse, rt.mean,
                     rt.median, rt.max);
  out << fmt::format("{:<28}{:>12.6f}{:>12.6f}{:>12.6f}{:>12.6f}\n",
                     fmt::format("RPE rot [deg] (d={})", ev.rpe.delta), rr.rmse, rr.mean,
                     rr.median, rr.max);
  out << "\n";
  out << fmt::format("KITTI devkit (ground-truth path {:.1f} m):\n", ev.kitti.gt_path_length_m);
  if (!ev.kitti.t_rel_percent) {
    out << "  " << ev.kitti.note << "\n";
    return out.str();
  }
  out << fmt::format("{:>12}{:>14}{:>20}{:>10}\n", "length [m]", "t_rel [%]",
                     "r_rel [deg/100m]", "pairs");
  for (const KittiLengthResult& p : ev.kitti.per_length) {
    out << fmt::format("{:>12.0f}{:>14.4f}{:>20.4f}{:>10}\n", p.length_m, p.t_rel_percent,
                       p.r_rel_deg_per_100m, p.pairs);
  }
  out << fmt::format("{:>12}{:>14.4f}{:>20.4f}{:>10}\n", "all", *ev.kitti.t_rel_percent,
                     *ev.kitti.r_rel_deg_per_100m, ev.kitti.pairs);
  return out.str();
}

}  // namespace hsdslam::eval
