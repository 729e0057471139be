#include "sparse/loop_closing.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <random>
#include <stdexcept>
#include <tuple>
#include <unordered_map>
#include <unordered_set>

#include "geometry/umeyama.h"
#include "sparse/frame.h"
#include "sparse/global_ba.h"
#include "sparse/matcher.h"
#include "sparse/optimizer.h"
#include "sparse/pose_graph.h"

namespace hsdslam::sparse {
namespace {

using Clock = std::chrono::steady_clock;
using geometry::SE3;

double MsSince(Clock::time_point t) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t).count();
}

constexpr double kChi2Ransac = 9.21;      // 99% chi-square, 2 DoF (Sim3Solver)
constexpr int kEssentialMinWeight = 100;  // covisibility edges of the essential graph

// A frame over a copy of a keyframe's features, so the matcher and motion-only BA can be reused.
Frame FrameOf(const KeyFrame& kf, const SE3& T_cam_world) {
  Frame f(std::make_shared<Features>(kf.features()), kf.frame_index(), kf.timestamp());
  f.T_cam_world = T_cam_world;
  return f;
}

std::vector<std::shared_ptr<MapPoint>> WindowPoints(
    const std::vector<std::shared_ptr<KeyFrame>>& window) {
  std::vector<std::shared_ptr<MapPoint>> out;
  std::unordered_set<uint64_t> seen;
  for (const auto& k : window) {
    for (const auto& mp : k->map_points()) {
      if (mp && !mp->bad() && seen.insert(mp->id()).second) out.push_back(mp);
    }
  }
  return out;
}

// Matches the window keyframes' points to the frame's unmatched keypoints by projection.
int ProjectWindow(Frame& frame, const std::vector<std::shared_ptr<KeyFrame>>& window, double th) {
  const Matcher matcher(0.75, true);
  for (const auto& w : window) {
    std::set<std::shared_ptr<MapPoint>> found;
    for (const auto& mp : frame.map_points) {
      if (mp) found.insert(mp);
    }
    matcher.SearchByProjection(frame, *w, found, th, kThLow);
  }
  return frame.NumMatched();
}

// Motion-only BA of the frame against its matches; outliers are unmatched. Returns the inliers.
int RefinePose(Frame& frame) {
  if (frame.NumMatched() < 3) return 0;
  const int inliers = OptimizePose(frame);
  for (size_t i = 0; i < frame.N(); ++i) {
    if (frame.outlier[i]) {
      frame.map_points[i] = nullptr;
      frame.outlier[i] = false;
    }
  }
  return inliers;
}

double AngleDeg(const SE3& a, const SE3& b) {
  return (a.Inverse() * b).Rotation().AngleRad() * 180.0 / M_PI;
}

}  // namespace

std::string LoopEvent::StageName(Stage stage) {
  return stage == Stage::kGlobalBA ? "global-ba" : "essential-graph";
}

void LoopClosingOptions::Check() const {
  auto positive = [](int v, const char* name) {
    if (v < 1) throw std::invalid_argument(std::string("loop closing: ") + name + " must be >= 1");
  };
  positive(min_map_keyframes, "min_map_keyframes");
  positive(num_candidates, "num_candidates");
  positive(min_bow_matches, "min_bow_matches");
  positive(ransac_iterations, "ransac_iterations");
  positive(min_projection_matches, "min_projection_matches");
  positive(min_optimised_inliers, "min_optimised_inliers");
  positive(min_final_matches, "min_final_matches");
  positive(min_verify_matches, "min_verify_matches");
  positive(min_coincidences, "min_coincidences");
  positive(global_ba_iterations, "global_ba_iterations");
  if (ransac_min_inliers < 3) {
    throw std::invalid_argument("loop closing: ransac_min_inliers must be >= 3");
  }
  if (min_keyframe_gap < 0) throw std::invalid_argument("loop closing: min_keyframe_gap < 0");
  if (!(max_drift_fraction >= 0) || !(max_drift_slack_m >= 0) || !(max_drift_deg_per_m >= 0) ||
      !(max_drift_slack_deg >= 0)) {
    throw std::invalid_argument("loop closing: the max_drift_* bounds must be >= 0");
  }
}

// A loop seen by fewer keyframes than min_coincidences, waiting for the following keyframes.
struct LoopClosing::Hypothesis {
  std::shared_ptr<KeyFrame> last_kf;  // the last keyframe that verified it
  SE3 T_cw_hat;                       // that keyframe's pose under the loop
  std::shared_ptr<KeyFrame> loop_kf;
  std::vector<std::shared_ptr<KeyFrame>> window;
  std::vector<std::shared_ptr<MapPoint>> matches;
  int coincidences = 0;
  int failures = 0;
};

struct LoopClosing::Verified {
  std::shared_ptr<KeyFrame> loop_kf;
  std::vector<std::shared_ptr<KeyFrame>> window;   // loop_kf and its best covisibles
  SE3 T_cw_hat;                                    // the current keyframe under the loop
  std::vector<std::shared_ptr<MapPoint>> matches;  // per current keypoint: a window point
  int num_matches = 0;
  int coincidences = 0;
};

struct LoopClosing::Detection {
  std::optional<Verified> accepted;  // a loop verified by enough keyframes
  double detect_ms = 0;
};

struct LoopClosing::GlobalBAJob {
  size_t loop_index = 0;
  size_t frame_index = 0;
  std::atomic<bool> abort{false};  // set under the map lock by a newer loop
  std::atomic<bool> done{false};
  GlobalBAResult result;
  double solve_ms = 0;
  LoopEvent event;  // the loop's essential-graph event, re-sent with the BA poses
  std::thread thread;
};

LoopClosing::LoopClosing(const LoopClosingOptions& options, Map& map, KeyFrameDatabase& database)
    : options_(options), map_(map), database_(database) {
  options_.Check();
  thread_ = std::thread([this] { Run(); });
}

LoopClosing::~LoopClosing() { Shutdown(); }

void LoopClosing::InsertKeyFrame(const std::shared_ptr<KeyFrame>& kf) {
  if (!options_.enabled || !kf) return;
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    if (stop_) return;
    if (early_kf_ == kf) {
      early_released_ = true;
    } else {
      queue_.emplace_back(kf, false);
    }
  }
  queue_cv_.notify_all();
}

void LoopClosing::BeginKeyFrame(const std::shared_ptr<KeyFrame>& kf) {
  if (!options_.enabled || !kf) return;
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    if (stop_) return;
    if (early_kf_) throw std::logic_error("LoopClosing: one early keyframe at a time");
    early_kf_ = kf;
    queue_.emplace_back(kf, true);
  }
  queue_cv_.notify_all();
}

void LoopClosing::WaitForDetection() {
  std::unique_lock<std::mutex> lock(queue_mutex_);
  detected_cv_.wait(lock, [this] { return !early_kf_ || early_detected_ || finished_; });
}

void LoopClosing::WaitUntilIdle() {
  std::unique_lock<std::mutex> lock(queue_mutex_);
  idle_cv_.wait(lock, [this] { return (queue_.empty() && !busy_) || finished_; });
}

void LoopClosing::Run() {
  for (;;) {
    std::shared_ptr<KeyFrame> kf;
    bool early = false;
    {
      std::unique_lock<std::mutex> lock(queue_mutex_);
      queue_cv_.wait(lock, [this] { return stop_ || !queue_.empty(); });
      if (queue_.empty()) {  // stopping, nothing left
        finished_ = true;
        break;
      }
      std::tie(kf, early) = queue_.front();
      queue_.pop_front();
      busy_ = true;
    }
    if (early) {
      ProcessEarly(kf);
    } else {
      ProcessKeyFrame(kf);
    }
    {
      std::lock_guard<std::mutex> lock(queue_mutex_);
      busy_ = false;
    }
    idle_cv_.notify_all();
  }
  idle_cv_.notify_all();
  detected_cv_.notify_all();
}

void LoopClosing::Shutdown() {
  {
    std::lock_guard<std::mutex> lock(queue_mutex_);
    stop_ = true;
  }
  queue_cv_.notify_all();
  if (thread_.joinable()) thread_.join();
  idle_cv_.notify_all();
  {
    std::lock_guard<std::mutex> lock(map_.mutex());
    if (active_job_) active_job_->abort.store(true);
    active_job_.reset();
  }
  std::lock_guard<std::mutex> lock(gba_mutex_);
  for (auto& job : jobs_) {
    if (job->thread.joinable()) job->thread.join();
  }
  jobs_.clear();
}

void LoopClosing::SetLoopObserver(Observer observer) {
  std::lock_guard<std::mutex> lock(state_mutex_);
  observer_ = std::move(observer);
}

std::vector<LoopRecord> LoopClosing::Loops() const {
  std::lock_guard<std::mutex> lock(state_mutex_);
  return records_;
}

LoopClosingStats LoopClosing::Stats() const {
  std::lock_guard<std::mutex> lock(state_mutex_);
  return stats_;
}

std::unique_lock<std::mutex> LoopClosing::LockMapWithMappingIdle() {
  for (;;) {
    if (mapping_ && !options_.deterministic) mapping_->WaitUntilIdle();
    std::unique_lock<std::mutex> lock(map_.mutex());
    // Holding the map lock, an idle local mapping cannot get into a keyframe's map work (it would
    // wait for the lock), so it stays out of the way until the lock is released.
    if (!mapping_ || options_.deterministic ||
        (mapping_->AcceptKeyFrames() && mapping_->KeyFramesInQueue() == 0)) {
      return lock;
    }
  }
}

void LoopClosing::Publish(const std::vector<LoopEvent>& events) {
  Observer observer;
  {
    std::lock_guard<std::mutex> lock(state_mutex_);
    observer = observer_;
  }
  if (!observer) return;
  for (const auto& e : events) observer(e);
}

std::vector<std::shared_ptr<KeyFrame>> LoopClosing::DetectCandidates(
    const std::shared_ptr<KeyFrame>& kf) {
  std::set<uint64_t> exclude = {kf->id()};
  for (const auto& c : kf->Covisibles()) exclude.insert(c->id());
  for (const auto& k : map_.KeyFrames()) {
    if (k->id() + static_cast<uint64_t>(options_.min_keyframe_gap) > kf->id())
      exclude.insert(k->id());
  }
  const auto found = database_.Query(kf->features().bow, exclude, 0.8);
  std::unordered_map<uint64_t, double> score;
  for (const auto& c : found) score[c.keyframe_id] = c.score;
  // Each candidate's score accumulated over its 10 best covisibles that also share words; the
  // group is represented by its best-scoring member (DetectNBestCandidates).
  struct Group {
    double accumulated;
    std::shared_ptr<KeyFrame> best;
  };
  std::vector<Group> groups;
  for (const auto& c : found) {
    auto k = map_.GetKeyFrame(c.keyframe_id);
    if (!k || k->bad()) continue;
    Group g{c.score, k};
    double best_score = c.score;
    for (const auto& n : k->BestCovisibles(10)) {
      auto it = score.find(n->id());
      if (it == score.end()) continue;
      g.accumulated += it->second;
      if (it->second > best_score) {
        best_score = it->second;
        g.best = n;
      }
    }
    groups.push_back(g);
  }
  std::stable_sort(groups.begin(), groups.end(), [](const Group& a, const Group& b) {
    if (a.accumulated != b.accumulated) return a.accumulated > b.accumulated;
    return a.best->id() < b.best->id();
  });
  std::vector<std::shared_ptr<KeyFrame>> out;
  std::set<uint64_t> taken;
  for (const auto& g : groups) {
    if (static_cast<int>(out.size()) >= options_.num_candidates) break;
    if (exclude.count(g.best->id()) != 0 || !taken.insert(g.best->id()).second) continue;
    out.push_back(g.best);
  }
  return out;
}

std::optional<LoopClosing::Verified> LoopClosing::VerifyCandidate(
    const std::shared_ptr<KeyFrame>& kf, const std::shared_ptr<KeyFrame>& candidate) {
  std::set<uint64_t> connected = {kf->id()};
  for (const auto& c : kf->Covisibles()) connected.insert(c->id());
  Verified v;
  v.loop_kf = candidate;
  v.window.push_back(candidate);
  for (const auto& n : candidate->BestCovisibles(10)) v.window.push_back(n);
  for (const auto& w : v.window) {
    if (connected.count(w->id()) != 0) return std::nullopt;  // the window reaches the current kf
  }

  // 1. BoW matches between the current keyframe and the window (unique points).
  Frame frame = FrameOf(*kf, kf->T_cam_world());
  std::vector<std::shared_ptr<MapPoint>> bow(kf->N());
  std::unordered_set<uint64_t> used;
  const Matcher bow_matcher(0.9, true);
  for (const auto& w : v.window) {
    std::vector<std::shared_ptr<MapPoint>> m;
    bow_matcher.SearchByBoW(*w, frame, &m);
    for (size_t i = 0; i < m.size() && i < bow.size(); ++i) {
      if (!m[i] || m[i]->bad() || bow[i] || !used.insert(m[i]->id()).second) continue;
      bow[i] = m[i];
    }
  }
  // 3D-3D pairs: the keypoint in the current camera (its depth, or its own map point) and the
  // window point in the world, with one window keyframe that observes it (for the inverse check).
  struct Pair {
    int idx;
    Eigen::Vector3d p_cam, p_world;
    const KeyFrame* observer;
    int observer_idx;
  };
  std::vector<Pair> pairs;
  const Features& f = kf->features();
  for (size_t i = 0; i < bow.size(); ++i) {
    if (!bow[i]) continue;
    std::optional<Eigen::Vector3d> p = f.UnprojectCam(i);
    if (!p) {
      const auto& own = kf->map_point(i);
      if (!own || own->bad()) continue;
      p = kf->T_cam_world() * own->position();
    }
    const KeyFrame* observer = nullptr;
    int observer_idx = -1;
    for (const auto& w : v.window) {
      if (auto idx = bow[i]->IndexIn(w->id())) {
        observer = w.get();
        observer_idx = *idx;
        break;
      }
    }
    if (!observer) continue;
    pairs.push_back({static_cast<int>(i), *p, bow[i]->position(), observer, observer_idx});
  }
  if (static_cast<int>(pairs.size()) < options_.min_bow_matches) return std::nullopt;

  // 2. RANSAC over minimal sets of 3 pairs (Sim3Solver with the scale fixed to 1). Inliers
  // reproject within the 99% bound both ways: the window point into the current keyframe, the
  // current keyframe's point into the window keyframe that observes the window point.
  const Calibration& c = kf->calib();
  auto reprojects = [&](const Eigen::Vector3d& p_cam, const Features& into, int idx) {
    if (p_cam.z() <= 0) return false;
    const Eigen::Vector2d uv = c.Project(p_cam);
    const cv::KeyPoint& kp = into.keys_un[idx];
    const double e2 = (uv - Eigen::Vector2d(kp.pt.x, kp.pt.y)).squaredNorm();
    return e2 * c.inv_level_sigma2[kp.octave] < kChi2Ransac;
  };
  auto count_inliers = [&](const SE3& T_cw, std::vector<char>* in) {
    int n = 0;
    in->assign(pairs.size(), 0);
    const SE3 T_wc_hat = T_cw.Inverse();
    for (size_t k = 0; k < pairs.size(); ++k) {
      const Pair& q = pairs[k];
      if (!reprojects(T_cw * q.p_world, f, q.idx)) continue;
      if (!reprojects(q.observer->T_cam_world() * (T_wc_hat * q.p_cam), q.observer->features(),
                      q.observer_idx)) {
        continue;
      }
      (*in)[k] = 1;
      ++n;
    }
    return n;
  };
  auto fit = [&](const std::vector<size_t>& idx, SE3* T_cw) {
    std::vector<geometry::Vec3> src, dst;
    for (size_t k : idx) {
      src.push_back(pairs[k].p_cam);
      dst.push_back(pairs[k].p_world);
    }
    try {
      *T_cw = geometry::UmeyamaAlign(src, dst, /*with_scale=*/false).T_dst_src.ToSE3().Inverse();
    } catch (const std::invalid_argument&) {
      return false;
    }
    return true;
  };
  std::mt19937_64 rng(options_.seed ^ (kf->id() * 0x9E3779B97F4A7C15ULL) ^ candidate->id());
  std::uniform_int_distribution<size_t> pick(0, pairs.size() - 1);
  int best_n = 0;
  SE3 best_T;
  std::vector<char> best_in, in;
  for (int it = 0; it < options_.ransac_iterations; ++it) {
    const size_t a = pick(rng), b = pick(rng), d = pick(rng);
    if (a == b || a == d || b == d) continue;
    SE3 T;
    if (!fit({a, b, d}, &T)) continue;
    const int n = count_inliers(T, &in);
    if (n > best_n) {
      best_n = n;
      best_T = T;
      best_in = in;
    }
  }
  if (best_n < options_.ransac_min_inliers) return std::nullopt;
  {
    std::vector<size_t> idx;
    for (size_t k = 0; k < pairs.size(); ++k) {
      if (best_in[k]) idx.push_back(k);
    }
    SE3 T;
    if (fit(idx, &T) && count_inliers(T, &in) >= best_n) {
      best_T = T;
      best_in = in;
    }
  }

  // 3. Guided matching with the RANSAC pose, motion-only refinement, reprojection.
  frame.T_cam_world = best_T;
  for (size_t k = 0; k < pairs.size(); ++k) {
    if (best_in[k]) frame.map_points[pairs[k].idx] = bow[pairs[k].idx];
  }
  if (ProjectWindow(frame, v.window, 8.0) < options_.min_projection_matches) return std::nullopt;
  if (RefinePose(frame) < options_.min_optimised_inliers) return std::nullopt;
  if (ProjectWindow(frame, v.window, 5.0) < options_.min_final_matches) return std::nullopt;
  v.num_matches = RefinePose(frame);
  if (v.num_matches < options_.min_final_matches) return std::nullopt;
  v.T_cw_hat = *frame.T_cam_world;
  v.matches = frame.map_points;
  if (!PlausibleCorrection(kf, candidate, v.T_cw_hat)) return std::nullopt;

  // 4. The current keyframe's covisibles must see the window where the loop puts them.
  v.coincidences = 1;
  const SE3 T_wc = kf->T_world_cam();
  int checked = 0;
  for (const auto& n : kf->BestCovisibles(10)) {
    if (v.coincidences >= options_.min_coincidences || checked >= 5) break;
    ++checked;
    Frame fn = FrameOf(*n, n->T_cam_world() * T_wc * v.T_cw_hat);
    if (ProjectWindow(fn, v.window, 3.0) >= options_.min_verify_matches) ++v.coincidences;
  }
  return v;
}

bool LoopClosing::PlausibleCorrection(const std::shared_ptr<KeyFrame>& kf,
                                      const std::shared_ptr<KeyFrame>& loop_kf,
                                      const SE3& T_cw_hat) {
  // The path the tracker drove between the two keyframes (culled keyframes just shorten it).
  const uint64_t lo = std::min(kf->id(), loop_kf->id()), hi = std::max(kf->id(), loop_kf->id());
  double path = 0;
  std::optional<Eigen::Vector3d> previous;
  for (const auto& k : map_.KeyFrames()) {
    if (k->id() < lo || k->id() > hi || k->bad()) continue;
    if (previous) path += (k->CameraCenter() - *previous).norm();
    previous = k->CameraCenter();
  }
  const SE3 before = kf->T_world_cam(), after = T_cw_hat.Inverse();
  const double dt = (after.Translation() - before.Translation()).norm();
  const double dr = AngleDeg(before, after);
  const bool ok = dt <= options_.max_drift_fraction * path + options_.max_drift_slack_m &&
                  dr <= options_.max_drift_deg_per_m * path + options_.max_drift_slack_deg;
  if (!ok) {
    std::lock_guard<std::mutex> s(state_mutex_);
    ++stats_.rejected_implausible;
  }
  return ok;
}

bool LoopClosing::RefineHypothesis(const std::shared_ptr<KeyFrame>& kf, Hypothesis* h) {
  if (!h->last_kf || h->last_kf->bad() || !h->loop_kf || h->loop_kf->bad()) return false;
  for (const auto& w : h->window) {
    if (w->bad()) return false;
  }
  const SE3 T_cw_hat = kf->T_cam_world() * h->last_kf->T_world_cam() * h->T_cw_hat;
  Frame frame = FrameOf(*kf, T_cw_hat);
  if (ProjectWindow(frame, h->window, 10.0) < options_.min_verify_matches) return false;
  if (RefinePose(frame) < options_.min_projection_matches) return false;
  ProjectWindow(frame, h->window, 5.0);
  const int n = RefinePose(frame);
  if (n < options_.min_final_matches) return false;
  if (!PlausibleCorrection(kf, h->loop_kf, *frame.T_cam_world)) return false;
  h->last_kf = kf;
  h->T_cw_hat = *frame.T_cam_world;
  h->matches = frame.map_points;
  ++h->coincidences;
  h->failures = 0;
  return true;
}

bool LoopClosing::ProcessKeyFrame(const std::shared_ptr<KeyFrame>& kf) {
  std::vector<LoopEvent> events;
  std::shared_ptr<GlobalBAJob> new_job;
  {
    const std::unique_lock<std::mutex> lock = LockMapWithMappingIdle();
    const Detection d = DetectLocked(kf);
    if (!d.accepted) return false;
    CloseLocked(kf, d, &events, &new_job);
  }
  Launch(new_job, events);
  return true;
}

// The early path: detection now, on the map as local mapping's edits left it (its BA solving on a
// copy), the correction once local mapping has written the BA back and handed the keyframe over.
void LoopClosing::ProcessEarly(const std::shared_ptr<KeyFrame>& kf) {
  Detection d;
  {
    const std::unique_lock<std::mutex> lock = LockMapWithMappingIdle();
    d = DetectLocked(kf);
  }
  {
    std::unique_lock<std::mutex> lock(queue_mutex_);
    early_detected_ = true;
    detected_cv_.notify_all();
    queue_cv_.wait(lock, [this] { return early_released_ || stop_; });
    const bool released = early_released_;
    early_kf_.reset();
    early_detected_ = early_released_ = false;
    if (!released) return;  // shut down before the hand-over: nothing is corrected
  }
  if (!d.accepted) return;
  std::vector<LoopEvent> events;
  std::shared_ptr<GlobalBAJob> new_job;
  {
    const std::unique_lock<std::mutex> lock = LockMapWithMappingIdle();
    if (kf->bad()) return;
    CloseLocked(kf, d, &events, &new_job);
  }
  Launch(new_job, events);
}

LoopClosing::Detection LoopClosing::DetectLocked(const std::shared_ptr<KeyFrame>& kf) {
  const auto t0 = Clock::now();
  Detection d;
  if (!kf || kf->bad() || !kf->features().has_bow) return d;
  size_t verified = 0, rejected = 0;
  bool hypothesis_alive = false;
  if (static_cast<int>(map_.NumKeyFrames()) >= options_.min_map_keyframes) {
    if (hypothesis_) {
      if (RefineHypothesis(kf, hypothesis_.get())) {
        hypothesis_alive = true;
        if (hypothesis_->coincidences >= options_.min_coincidences) {
          Verified v;
          v.loop_kf = hypothesis_->loop_kf;
          v.window = hypothesis_->window;
          v.T_cw_hat = hypothesis_->T_cw_hat;
          v.matches = hypothesis_->matches;
          for (const auto& mp : v.matches) v.num_matches += mp ? 1 : 0;
          v.coincidences = hypothesis_->coincidences;
          d.accepted = std::move(v);
        }
      } else if (++hypothesis_->failures >= 2) {
        hypothesis_.reset();
      }
    }
    if (!d.accepted && !hypothesis_alive) d.accepted = VerifyCandidates(kf, &verified, &rejected);
  }
  d.detect_ms = MsSince(t0);
  std::lock_guard<std::mutex> s(state_mutex_);
  ++stats_.keyframes_queried;
  stats_.candidates_verified += verified;
  stats_.candidates_rejected += rejected;
  stats_.detect_ms_total += d.detect_ms;
  return d;
}

// The best BoW groups in turn: the first verified by enough keyframes is accepted; the best of
// the others waits for the following keyframes as the hypothesis.
std::optional<LoopClosing::Verified> LoopClosing::VerifyCandidates(
    const std::shared_ptr<KeyFrame>& kf, size_t* verified, size_t* rejected) {
  for (const auto& cand : DetectCandidates(kf)) {
    ++*verified;
    std::optional<Verified> v = VerifyCandidate(kf, cand);
    if (!v) {
      ++*rejected;
      continue;
    }
    if (v->coincidences >= options_.min_coincidences) return v;
    if (!hypothesis_ || v->coincidences > hypothesis_->coincidences) {
      hypothesis_ = std::make_unique<Hypothesis>();
      hypothesis_->last_kf = kf;
      hypothesis_->T_cw_hat = v->T_cw_hat;
      hypothesis_->loop_kf = v->loop_kf;
      hypothesis_->window = v->window;
      hypothesis_->matches = v->matches;
      hypothesis_->coincidences = v->coincidences;
    }
  }
  return std::nullopt;
}

void LoopClosing::CloseLocked(const std::shared_ptr<KeyFrame>& kf, const Detection& d,
                              std::vector<LoopEvent>* events,
                              std::shared_ptr<GlobalBAJob>* new_job) {
  // A running global BA is outdated by the correction: its result is dropped, whenever it ends.
  if (active_job_) {
    active_job_->abort.store(true);
    active_job_.reset();
    std::lock_guard<std::mutex> s(state_mutex_);
    ++stats_.global_ba_aborted;
  }
  const auto t1 = Clock::now();
  LoopEvent event;
  LoopRecord record;
  Correct(kf, *d.accepted, &event, &record);
  record.detect_ms = d.detect_ms;
  record.correct_ms = MsSince(t1);
  hypothesis_.reset();
  last_loop_kf_ = kf->id();
  {
    std::lock_guard<std::mutex> s(state_mutex_);
    event.loop_index = records_.size();
    records_.push_back(record);
    ++stats_.loops;
  }
  events->push_back(event);
  if (options_.global_ba) StartGlobalBALocked(kf, event, new_job);
}

void LoopClosing::StartGlobalBALocked(const std::shared_ptr<KeyFrame>& kf, const LoopEvent& event,
                                      std::shared_ptr<GlobalBAJob>* new_job) {
  auto job = std::make_shared<GlobalBAJob>();
  job->loop_index = event.loop_index;
  job->frame_index = kf->frame_index();
  job->event = event;
  active_job_ = job;
  auto snapshot = std::make_shared<MapSnapshot>(SnapshotMap(map_));
  job->thread = std::thread([this, job = job.get(), snapshot] {
    const auto t = Clock::now();
    job->result = GlobalBundleAdjustment(*snapshot, options_.global_ba_iterations, &job->abort);
    job->solve_ms = MsSince(t);
    std::vector<LoopEvent> merged;
    if (!options_.deterministic) {
      const std::unique_lock<std::mutex> map_lock = LockMapWithMappingIdle();
      MergeLocked(*job, &merged);
    }
    job->done.store(true);
    Publish(merged);
  });
  *new_job = job;
  std::lock_guard<std::mutex> s(state_mutex_);
  ++stats_.global_ba_runs;
}

// Outside the map lock: keeps the new global-BA job (joining the ended ones) and publishes.
void LoopClosing::Launch(const std::shared_ptr<GlobalBAJob>& new_job,
                         const std::vector<LoopEvent>& events) {
  if (new_job) {
    std::lock_guard<std::mutex> lock(gba_mutex_);
    // Join the jobs that have ended (aborted or merged) and keep the new one.
    std::vector<std::shared_ptr<GlobalBAJob>> keep;
    for (auto& job : jobs_) {
      if (job->done.load() || job->abort.load()) {
        if (job->thread.joinable()) job->thread.join();
      } else {
        keep.push_back(job);
      }
    }
    keep.push_back(new_job);
    jobs_ = std::move(keep);
  }
  Publish(events);
}

void LoopClosing::Correct(const std::shared_ptr<KeyFrame>& kf, const Verified& v, LoopEvent* event,
                          LoopRecord* record) {
  std::map<uint64_t, SE3> before;  // T_cam_world as tracked, before the correction
  for (const auto& k : map_.KeyFrames()) {
    if (!k->bad()) before[k->id()] = k->T_cam_world();
  }
  const SE3 T_wc_before = kf->T_world_cam();

  // 1. The current keyframe's window moves rigidly with it to where the loop puts it; so do the
  // points it sees (each once, with the first window keyframe that has it).
  std::vector<std::shared_ptr<KeyFrame>> window = {kf};
  for (const auto& n : kf->Covisibles()) window.push_back(n);
  std::set<uint64_t> window_ids;
  std::unordered_map<uint64_t, uint64_t> corrected_by;  // point id -> keyframe id
  std::map<uint64_t, SE3> corrected;
  for (const auto& k : window) {
    window_ids.insert(k->id());
    corrected[k->id()] = k->T_cam_world() * T_wc_before * v.T_cw_hat;
  }
  for (const auto& k : window) {
    const SE3 world_move = corrected.at(k->id()).Inverse() * k->T_cam_world();
    for (const auto& mp : k->map_points()) {
      if (!mp || mp->bad() || corrected_by.count(mp->id()) != 0) continue;
      mp->set_position(world_move * mp->position());
      corrected_by[mp->id()] = k->id();
    }
  }
  for (const auto& k : window) k->SetPose(corrected.at(k->id()));

  // 2. Fusion: the loop matches replace the current keyframe's points, then the loop window's
  // points are fused into the whole corrected window.
  for (size_t i = 0; i < v.matches.size() && i < kf->N(); ++i) {
    const auto& loop_mp = v.matches[i];
    if (!loop_mp || loop_mp->bad()) continue;
    const auto cur = kf->map_point(i);
    if (cur && !cur->bad()) {
      if (cur != loop_mp) map_.Replace(cur, loop_mp);
    } else if (loop_mp->observations().count(kf->id()) == 0) {
      map_.AddObservation(loop_mp, kf, static_cast<int>(i));
    }
  }
  const auto loop_points = WindowPoints(v.window);
  const Matcher fuse_matcher(0.8, true);
  for (const auto& k : window) {
    if (!k->bad()) fuse_matcher.Fuse(k, loop_points, map_, 4.0);
  }

  // 3. Loop connections: covisibility links that fusion created between the two sides.
  std::map<uint64_t, std::set<uint64_t>> loop_connections;
  for (const auto& k : window) {
    if (k->bad()) continue;
    std::set<uint64_t> previous;
    for (const auto& n : k->Covisibles()) previous.insert(n->id());
    map_.UpdateConnections(k);
    for (const auto& n : k->Covisibles()) {
      if (previous.count(n->id()) == 0 && window_ids.count(n->id()) == 0) {
        loop_connections[k->id()].insert(n->id());
      }
    }
  }
  loop_connections[kf->id()].insert(v.loop_kf->id());

  // 4. Essential graph: new loop links (measured with the corrected poses), spanning tree, past
  // loops and strong covisibility (measured with the poses before the correction).
  std::map<uint64_t, SE3> poses;
  std::map<uint64_t, std::shared_ptr<KeyFrame>> kfs;
  for (const auto& k : map_.KeyFrames()) {
    if (k->bad() || before.count(k->id()) == 0) continue;
    poses[k->id()] = k->T_cam_world();
    kfs[k->id()] = k;
  }
  std::vector<PoseGraphEdge> edges;
  std::set<std::pair<uint64_t, uint64_t>> inserted;
  auto key = [](uint64_t a, uint64_t b) { return std::make_pair(std::min(a, b), std::max(a, b)); };
  auto add_edge = [&](uint64_t i, uint64_t j, const std::map<uint64_t, SE3>& measured) {
    if (i == j || poses.count(i) == 0 || poses.count(j) == 0) return;
    if (!inserted.insert(key(i, j)).second) return;
    edges.push_back({i, j, measured.at(j) * measured.at(i).Inverse(), 1.0});
  };
  for (const auto& [i, conns] : loop_connections) {
    auto ki = kfs.find(i);
    if (ki == kfs.end()) continue;
    for (uint64_t j : conns) {
      const bool the_loop = i == kf->id() && j == v.loop_kf->id();
      if (!the_loop && ki->second->Weight(j) < kEssentialMinWeight) continue;
      add_edge(i, j, poses);
    }
  }
  for (const auto& [id, k] : kfs) {
    if (auto p = k->parent(); p && !p->bad()) add_edge(id, p->id(), before);
  }
  for (const auto& [a, b] : loop_edges_) add_edge(a, b, before);
  for (const auto& [id, k] : kfs) {
    for (const auto& n : k->CovisiblesByWeight(kEssentialMinWeight)) {
      if (n->id() < id) add_edge(id, n->id(), before);
    }
  }
  std::vector<uint64_t> fixed;
  if (auto first = map_.InitialKeyFrameId()) fixed.push_back(*first);
  const std::map<uint64_t, SE3> pre_graph = poses;
  OptimizePoseGraph(&poses, edges, fixed, PoseGraphOptions{});
  for (const auto& [id, T] : poses) kfs.at(id)->SetPose(T);

  // 5. Every point moves with the keyframe that corrected it, or else its reference keyframe.
  for (const auto& mp : map_.MapPoints()) {
    if (mp->bad()) continue;
    auto it = corrected_by.find(mp->id());
    uint64_t ref_id = it != corrected_by.end() ? it->second : mp->reference_kf_id();
    if (pre_graph.count(ref_id) == 0) {
      bool found = false;
      for (const auto& [kf_id, idx] : mp->observations()) {
        if (pre_graph.count(kf_id) != 0) {
          ref_id = kf_id;
          found = true;
          break;
        }
      }
      if (!found) continue;
    }
    mp->set_position(kfs.at(ref_id)->T_world_cam() * (pre_graph.at(ref_id) * mp->position()));
    map_.UpdateNormalAndDepth(*mp);
  }
  loop_edges_.insert(key(kf->id(), v.loop_kf->id()));

  event->stage = LoopEvent::Stage::kEssentialGraph;
  event->keyframe_id = kf->id();
  event->frame_index = kf->frame_index();
  event->timestamp = kf->timestamp();
  event->matched_keyframe_id = v.loop_kf->id();
  event->matched_frame_index = v.loop_kf->frame_index();
  event->T_world_kf_before = T_wc_before;
  event->T_world_kf_after = v.T_cw_hat.Inverse();
  event->matches = v.num_matches;
  for (const auto& [id, k] : kfs) event->keyframe_T_world_cam[id] = k->T_world_cam();
  record->frame_index = kf->frame_index();
  record->keyframe_id = kf->id();
  record->matched_keyframe_id = v.loop_kf->id();
  record->matched_frame_index = v.loop_kf->frame_index();
  record->correction_m =
      (event->T_world_kf_after.Translation() - event->T_world_kf_before.Translation()).norm();
  record->correction_deg = AngleDeg(event->T_world_kf_before, event->T_world_kf_after);
  record->matches = v.num_matches;
}

void LoopClosing::MergeLocked(GlobalBAJob& job, std::vector<LoopEvent>* events) {
  if (job.abort.load() || job.result.aborted || active_job_.get() != &job) return;
  active_job_.reset();
  MergeGlobalBAResult(job.result, map_);
  LoopEvent e = job.event;
  e.stage = LoopEvent::Stage::kGlobalBA;
  e.keyframe_T_world_cam.clear();
  for (const auto& k : map_.KeyFrames()) {
    if (!k->bad()) e.keyframe_T_world_cam[k->id()] = k->T_world_cam();
  }
  events->push_back(std::move(e));
  std::lock_guard<std::mutex> s(state_mutex_);
  if (job.loop_index < records_.size()) {
    records_[job.loop_index].global_ba_ms = job.solve_ms;
    records_[job.loop_index].global_ba_merged = true;
  }
  ++stats_.global_ba_merged;
}

std::optional<size_t> LoopClosing::PendingGlobalBAFrame() const {
  std::lock_guard<std::mutex> lock(map_.mutex());
  if (!active_job_) return std::nullopt;
  return active_job_->frame_index;
}

void LoopClosing::MergeGlobalBA() {
  std::shared_ptr<GlobalBAJob> job;
  {
    std::lock_guard<std::mutex> lock(map_.mutex());
    job = active_job_;
  }
  if (!job) return;
  {
    std::lock_guard<std::mutex> lock(gba_mutex_);
    if (job->thread.joinable()) job->thread.join();
  }
  if (!options_.deterministic) return;  // the BA thread merged (or dropped) it itself
  std::vector<LoopEvent> events;
  {
    std::lock_guard<std::mutex> lock(map_.mutex());
    MergeLocked(*job, &events);
  }
  Publish(events);
}

}  // namespace hsdslam::sparse
