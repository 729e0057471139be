#include "sparse/optimizer.h"

#include <ceres/ceres.h>

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <unordered_map>

#include "sparse/reprojection.h"

namespace hsdslam::sparse {

namespace {

Intrinsics IntrinsicsOf(const Calibration& c) { return {c.fx, c.fy, c.cx, c.cy, c.bf}; }

Measurement MeasurementOf(const Features& f, size_t i) {
  const cv::KeyPoint& kp = f.keys_un[i];
  Measurement m;
  m.u = kp.pt.x;
  m.v = kp.pt.y;
  m.u_right = f.u_right[i];
  m.inv_sigma = std::sqrt(f.calib->inv_level_sigma2[kp.octave]);
  return m;
}

double Chi2(const geometry::SE3& T, const Eigen::Vector3d& p, const Measurement& m,
            const Intrinsics& K, bool* in_front) {
  Eigen::Vector3d r;
  *in_front = ReprojectionResidual(T, p, m, K, &r, nullptr, nullptr);
  return r.squaredNorm();
}

}  // namespace

int OptimizePose(Frame& frame) {
  if (!frame.T_cam_world) return 0;
  const Features& f = frame.features();
  const Intrinsics K = IntrinsicsOf(*f.calib);
  struct Edge {
    size_t idx;
    Measurement m;
    Eigen::Vector3d p;
    std::unique_ptr<ceres::CostFunction> cost;
  };
  std::vector<Edge> edges;
  for (size_t i = 0; i < frame.N(); ++i) {
    const auto& mp = frame.map_points[i];
    if (!mp) continue;
    Edge e{i, MeasurementOf(f, i), mp->position(), nullptr};
    // Behind the camera at the initial pose: an outlier, and a residual the solver cannot evaluate.
    bool in_front = false;
    Chi2(*frame.T_cam_world, e.p, e.m, K, &in_front);
    frame.outlier[i] = !in_front;
    if (!in_front) continue;
    if (e.m.Stereo()) {
      e.cost = std::make_unique<PoseOnlyReprojectionCost<3>>(e.m, K, e.p);
    } else {
      e.cost = std::make_unique<PoseOnlyReprojectionCost<2>>(e.m, K, e.p);
    }
    edges.push_back(std::move(e));
  }
  if (edges.size() < 3) return 0;

  SE3LeftManifold manifold;
  ceres::HuberLoss huber_mono(std::sqrt(kChi2Mono));
  ceres::HuberLoss huber_stereo(std::sqrt(kChi2Stereo));
  const PoseParams initial = ToParams(*frame.T_cam_world);
  PoseParams x = initial;
  ceres::Solver::Options options;
  options.linear_solver_type = ceres::DENSE_QR;
  options.max_num_iterations = 10;
  options.num_threads = 1;
  options.logging_type = ceres::SILENT;
  int num_bad = 0;
  for (int round = 0; round < 4; ++round) {
    x = initial;  // ORB-SLAM restarts every round; only the outlier labels carry
                  // over
    ceres::Problem problem(CallerOwnedProblemOptions());
    problem.AddParameterBlock(x.data(), 7, &manifold);
    int active = 0;
    for (auto& e : edges) {
      if (frame.outlier[e.idx]) continue;
      ceres::LossFunction* loss = nullptr;
      if (round < 3) loss = e.m.Stereo() ? &huber_stereo : &huber_mono;
      problem.AddResidualBlock(e.cost.get(), loss, x.data());
      ++active;
    }
    if (active < 10) break;
    ceres::Solver::Summary summary;
    ceres::Solve(options, &problem, &summary);
    const geometry::SE3 T = FromParams(x.data());
    num_bad = 0;
    for (auto& e : edges) {
      bool in_front = false;
      const double chi2 = Chi2(T, e.p, e.m, K, &in_front);
      const bool bad = !in_front || chi2 > (e.m.Stereo() ? kChi2Stereo : kChi2Mono);
      frame.outlier[e.idx] = bad;
      num_bad += bad ? 1 : 0;
    }
    if (static_cast<int>(edges.size()) - num_bad < 10) break;
  }
  frame.T_cam_world = FromParams(x.data());
  return static_cast<int>(edges.size()) - num_bad;
}

void LocalBAOptions::Check() const {
  if (iterations < 1) throw std::invalid_argument("local BA: iterations must be >= 1");
  if (max_keyframes < 2) throw std::invalid_argument("local BA: max_keyframes must be >= 2");
  if (max_fixed_keyframes < 1) {
    throw std::invalid_argument("local BA: max_fixed_keyframes must be >= 1");
  }
  if (!(max_time_s >= 0)) throw std::invalid_argument("local BA: max_time_s must be >= 0");
}

struct LocalBAJob::Data {
  struct Obs {
    std::shared_ptr<KeyFrame> kf;
    std::shared_ptr<MapPoint> mp;
    int idx;
    Measurement m;
    size_t pose_slot, point_slot;
    bool in_front;  // at the start; one behind is left out of the solve and erased by Apply
  };
  LocalBAOptions options;
  std::shared_ptr<KeyFrame> kf;
  std::vector<std::shared_ptr<KeyFrame>> kfs;  // window first, then fixed observers
  std::vector<std::shared_ptr<MapPoint>> points;
  std::vector<PoseParams> poses;
  std::vector<std::array<double, 3>> positions;
  std::vector<bool> fixed;
  std::vector<Obs> obs;
  Intrinsics K;
  LocalBAStats stats;
};

namespace {

// The fixed observers: keyframes outside the window that see its points, most observations first
// (ties by id), at most `max` of them.
std::vector<std::shared_ptr<KeyFrame>> FixedObservers(
    const std::vector<std::shared_ptr<MapPoint>>& points,
    const std::unordered_map<uint64_t, size_t>& in_window, const Map& map, int max, int* dropped) {
  std::unordered_map<uint64_t, int> count;
  for (const auto& mp : points) {
    for (const auto& [id, idx] : mp->observations()) {
      if (in_window.count(id) == 0) ++count[id];
    }
  }
  std::vector<std::pair<int, uint64_t>> ranked;
  for (const auto& [id, n] : count) ranked.emplace_back(-n, id);
  std::sort(ranked.begin(), ranked.end());
  std::vector<std::shared_ptr<KeyFrame>> out;
  for (const auto& [neg, id] : ranked) {
    if (static_cast<int>(out.size()) >= max) {
      ++*dropped;
      continue;
    }
    if (auto k = map.GetKeyFrame(id)) out.push_back(k);
  }
  return out;
}

}  // namespace

LocalBAJob::LocalBAJob(std::unique_ptr<Data> data) : d_(std::move(data)) {}
LocalBAJob::~LocalBAJob() = default;
const std::shared_ptr<KeyFrame>& LocalBAJob::keyframe() const { return d_->kf; }

std::unique_ptr<LocalBAJob> LocalBAJob::Build(const std::shared_ptr<KeyFrame>& kf, Map& map,
                                              const LocalBAOptions& options, LocalBAStats* stats) {
  options.Check();
  auto d = std::make_unique<Data>();
  d->options = options;
  d->kf = kf;
  std::lock_guard<std::mutex> lock(map.mutex());
  if (kf->bad()) return nullptr;
  d->K = IntrinsicsOf(kf->calib());
  std::unordered_map<uint64_t, size_t> kf_slot;
  const auto first_id = map.InitialKeyFrameId();
  int num_fixed = 0;
  auto add_kf = [&](const std::shared_ptr<KeyFrame>& k, bool is_fixed) {
    kf_slot[k->id()] = d->kfs.size();
    d->kfs.push_back(k);
    d->poses.push_back(ToParams(k->T_cam_world()));
    const bool f = is_fixed || k->id() == first_id;
    d->fixed.push_back(f);
    num_fixed += f ? 1 : 0;
  };
  add_kf(kf, false);
  for (const auto& n : kf->BestCovisibles(static_cast<size_t>(options.max_keyframes - 1))) {
    add_kf(n, false);
  }
  LocalBAStats& st = d->stats;
  st.keyframes = static_cast<int>(d->kfs.size());
  std::unordered_map<uint64_t, size_t> mp_slot;
  for (size_t s = 0; s < static_cast<size_t>(st.keyframes); ++s) {
    for (const auto& mp : d->kfs[s]->map_points()) {
      if (!mp || mp->bad() || mp_slot.count(mp->id()) != 0) continue;
      mp_slot[mp->id()] = d->points.size();
      d->points.push_back(mp);
      const Eigen::Vector3d& p = mp->position();
      d->positions.push_back({p.x(), p.y(), p.z()});
    }
  }
  // Observers of local points outside the window constrain it without moving.
  for (const auto& k :
       FixedObservers(d->points, kf_slot, map, options.max_fixed_keyframes, &st.fixed_dropped)) {
    add_kf(k, true);
  }
  st.fixed_keyframes = num_fixed;
  st.points = static_cast<int>(d->points.size());
  if (stats) *stats = st;
  if (num_fixed == 0 || d->points.empty()) return nullptr;
  for (size_t pi = 0; pi < d->points.size(); ++pi) {
    for (const auto& [id, idx] : d->points[pi]->observations()) {
      auto it = kf_slot.find(id);
      if (it == kf_slot.end()) continue;
      const auto& k = d->kfs[it->second];
      const Measurement m = MeasurementOf(k->features(), idx);
      bool in_front = false;
      Chi2(k->T_cam_world(), d->points[pi]->position(), m, d->K, &in_front);
      d->obs.push_back({k, d->points[pi], idx, m, it->second, pi, in_front});
      st.behind += in_front ? 0 : 1;
    }
  }
  st.observations = static_cast<int>(d->obs.size());
  if (stats) *stats = st;
  return std::unique_ptr<LocalBAJob>(new LocalBAJob(std::move(d)));
}

void LocalBAJob::Solve(const std::atomic<bool>* abort) {
  Data& d = *d_;
  SE3LeftManifold manifold;
  ceres::HuberLoss huber_mono(std::sqrt(kChi2Mono));
  ceres::HuberLoss huber_stereo(std::sqrt(kChi2Stereo));
  std::vector<std::unique_ptr<ceres::CostFunction>> costs;
  costs.reserve(d.obs.size());
  ceres::Problem problem(CallerOwnedProblemOptions());
  for (size_t s = 0; s < d.kfs.size(); ++s) {
    problem.AddParameterBlock(d.poses[s].data(), 7, &manifold);
    if (d.fixed[s]) problem.SetParameterBlockConstant(d.poses[s].data());
  }
  for (const auto& o : d.obs) {
    if (!o.in_front) continue;
    if (o.m.Stereo()) {
      costs.push_back(std::make_unique<ReprojectionCost<3>>(o.m, d.K));
    } else {
      costs.push_back(std::make_unique<ReprojectionCost<2>>(o.m, d.K));
    }
    problem.AddResidualBlock(costs.back().get(), o.m.Stereo() ? &huber_stereo : &huber_mono,
                             d.poses[o.pose_slot].data(), d.positions[o.point_slot].data());
  }
  if (costs.empty()) return;  // every observation behind its keyframe: Apply erases them
  ceres::Solver::Options options = BundleAdjustmentSolverOptions(d.options.iterations);
  options.linear_solver_ordering = PointsFirstOrdering(problem, d.positions, d.poses);
  // The reduced camera system of a bounded window (at most max_keyframes poses) is small and
  // dense: a dense Cholesky beats the sparse one's set-up (14 % of a local BA, measured).
  options.linear_solver_type = ceres::DENSE_SCHUR;
  if (d.options.max_time_s > 0) options.max_solver_time_in_seconds = d.options.max_time_s;
  AbortCallback callback(abort);
  options.callbacks.push_back(&callback);
  ceres::Solver::Summary summary;
  ceres::Solve(options, &problem, &summary);
  d.stats.aborted = summary.termination_type == ceres::USER_FAILURE;
  d.stats.iterations = static_cast<int>(summary.iterations.size());
  d.stats.ran = true;
}

LocalBAStats LocalBAJob::Apply(Map& map) {
  Data& d = *d_;
  std::lock_guard<std::mutex> lock(map.mutex());
  for (const auto& o : d.obs) {
    if (o.kf->bad() || o.mp->bad()) continue;
    const auto idx = o.mp->IndexIn(o.kf->id());
    if (!idx || *idx != o.idx) continue;
    bool in_front = false;
    const Eigen::Vector3d p(d.positions[o.point_slot][0], d.positions[o.point_slot][1],
                            d.positions[o.point_slot][2]);
    const double chi2 = Chi2(FromParams(d.poses[o.pose_slot].data()), p, o.m, d.K, &in_front);
    if (!in_front || chi2 > (o.m.Stereo() ? kChi2Stereo : kChi2Mono)) {
      map.EraseObservation(o.mp, o.kf->id());
      ++d.stats.outliers_erased;
    }
  }
  for (size_t s = 0; s < d.kfs.size(); ++s) {
    if (!d.fixed[s] && !d.kfs[s]->bad()) d.kfs[s]->SetPose(FromParams(d.poses[s].data()));
  }
  for (size_t pi = 0; pi < d.points.size(); ++pi) {
    if (d.points[pi]->bad()) continue;
    const auto& x = d.positions[pi];
    d.points[pi]->set_position(Eigen::Vector3d(x[0], x[1], x[2]));
    map.UpdateNormalAndDepth(*d.points[pi]);
  }
  return d.stats;
}

LocalBAStats LocalBundleAdjustment(const std::shared_ptr<KeyFrame>& kf, Map& map,
                                   const std::atomic<bool>* abort, const LocalBAOptions& options) {
  LocalBAStats stats;
  std::unique_ptr<LocalBAJob> job = LocalBAJob::Build(kf, map, options, &stats);
  if (!job) return stats;
  job->Solve(abort);
  return job->Apply(map);
}

}  // namespace hsdslam::sparse
