// Loop closing (ORB-SLAM3 V1.0 LoopClosing, RGB-D: SE3, scale fixed to 1): bag-of-words candidates
// for each keyframe local mapping has finished, geometric verification (3D-3D RANSAC, guided
// matching, motion-only refinement, verification on covisible or following keyframes), then the
// correction (propagation to the covisible window, fusion of duplicates, essential-graph
// optimisation) and a global BA on a snapshot of the map, merged into the map that kept changing.
// Each accepted loop is published as a LoopEvent; the library does not know who listens.
//
// Threads: keyframes are queued by InsertKeyFrame (the local-mapping observer) and processed in the
// loop closer's own thread; detection and correction hold the map mutex. The global BA solves in a
// further thread on copies; in deterministic mode its result is merged only when the owner calls
// MergeGlobalBA(), so a run does not depend on timing. A new loop drops a running global BA.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "geometry/se3.h"
#include "sparse/keyframe_database.h"
#include "sparse/local_mapping.h"
#include "sparse/map.h"

namespace hsdslam::sparse {

struct LoopClosingOptions {
  bool enabled = true;
  int min_map_keyframes = 12;  // ORB-SLAM3: no detection in a map with fewer keyframes
  int num_candidates = 3;      // best BoW groups verified per keyframe
  // Ours: candidates must be at least this many keyframes older than the query (consecutive
  // keyframes that lost covisibility are not a loop).
  int min_keyframe_gap = 10;
  int min_bow_matches = 20;
  int ransac_iterations = 300;
  int ransac_min_inliers = 15;
  int min_projection_matches = 50;  // window points projected with the RANSAC pose (radius 8)
  int min_optimised_inliers = 20;
  int min_final_matches = 80;   // after reprojection with the refined pose (radius 5)
  int min_verify_matches = 30;  // per covisible / following keyframe (radius 3)
  int min_coincidences = 3;     // keyframes that must verify the loop
  // Ours: a loop whose correction exceeds what drift over the path between the two keyframes can
  // explain is perceptual aliasing (repeated facades), not a loop: |t_hat - t| must stay below
  // max_drift_fraction * path + max_drift_slack_m, the rotation below
  // max_drift_deg_per_m * path + max_drift_slack_deg.
  double max_drift_fraction = 0.05;
  double max_drift_slack_m = 0.5;
  double max_drift_deg_per_m = 0.1;
  double max_drift_slack_deg = 5.0;
  // ORB-SLAM runs 10; Ceres' Levenberg-Marquardt is not converged there after a loop (the cost
  // still falls 0.4 % per iteration on the default loop): 30 gave t_rel 0.86 -> 0.64 % (mean of
  // ten loop renders, file depth; docs/BENCHMARKS.md, "Global BA").
  int global_ba_iterations = 30;
  bool global_ba = true;
  bool deterministic = true;  // global BA merged only by MergeGlobalBA()
  uint64_t seed = 1;          // RANSAC samples
  void Check() const;         // throws std::invalid_argument
};

struct LoopEvent {
  enum class Stage { kEssentialGraph, kGlobalBA };
  static std::string StageName(Stage stage);  // "essential-graph", "global-ba"
  Stage stage = Stage::kEssentialGraph;
  size_t loop_index = 0;  // 0 for the first accepted loop
  uint64_t keyframe_id = 0;
  size_t frame_index = 0;
  double timestamp = 0;
  uint64_t matched_keyframe_id = 0;
  size_t matched_frame_index = 0;
  geometry::SE3 T_world_kf_before;  // P_kf: the keyframe as tracked, before the correction
  geometry::SE3 T_world_kf_after;   // P_kf_hat: as the loop constraint places it
  // Every keyframe's T_world_cam after the essential graph (kEssentialGraph) or the global BA.
  std::map<uint64_t, geometry::SE3> keyframe_T_world_cam;
  int matches = 0;  // map-point matches that verified the loop
};

// One accepted loop, as `hsdslam sparse` writes it to loops.csv.
struct LoopRecord {
  size_t frame_index = 0;
  uint64_t keyframe_id = 0, matched_keyframe_id = 0;
  size_t matched_frame_index = 0;
  double correction_m = 0, correction_deg = 0;  // |P_kf_hat vs P_kf|
  int matches = 0;
  double detect_ms = 0, correct_ms = 0;  // detection+verification of the accepting keyframe
  double global_ba_ms = -1;              // solve time; -1 while not done or when aborted/off
  bool global_ba_merged = false;
};

struct LoopClosingStats {
  size_t keyframes_queried = 0;
  size_t candidates_verified = 0;
  size_t candidates_rejected = 0;
  size_t rejected_implausible = 0;  // verified geometrically, but too far from the tracked pose
  size_t loops = 0;
  size_t global_ba_runs = 0, global_ba_merged = 0, global_ba_aborted = 0;
  double detect_ms_total = 0;
};

class LoopClosing {
 public:
  using Observer = std::function<void(const LoopEvent&)>;

  LoopClosing(const LoopClosingOptions& options, Map& map, KeyFrameDatabase& database);
  ~LoopClosing();
  LoopClosing(const LoopClosing&) = delete;
  LoopClosing& operator=(const LoopClosing&) = delete;

  // Queues a keyframe local mapping has finished (called from the local-mapping thread). For the
  // keyframe of BeginKeyFrame it lets that keyframe's correction go ahead instead.
  void InsertKeyFrame(const std::shared_ptr<KeyFrame>& kf);
  // Detection beside local mapping's BA solve (LocalMapping::DetectionHooks): queues the keyframe
  // for detection on the map as it is now; WaitForDetection() blocks until that is done, and the
  // correction of a loop it accepts waits for the keyframe's InsertKeyFrame, after local mapping
  // has written its BA back. One such keyframe at a time; the caller writes nothing to the map
  // between BeginKeyFrame and WaitForDetection.
  void BeginKeyFrame(const std::shared_ptr<KeyFrame>& kf);
  void WaitForDetection();
  // Blocks until every queued keyframe is detected (and corrected). A global BA may still run.
  void WaitUntilIdle();
  // Detection (and correction when a loop is accepted) of one keyframe in the caller's thread,
  // what the loop thread does with each queued keyframe (for tests and synchronous callers: not
  // while the thread has work queued). The caller must not hold the map mutex. Returns true when
  // a loop was closed.
  bool ProcessKeyFrame(const std::shared_ptr<KeyFrame>& kf);

  // The frame index of the loop whose global BA is running or waiting to be merged.
  std::optional<size_t> PendingGlobalBAFrame() const;
  // Waits for a running global BA and merges its result into the map (deterministic mode; in
  // free-running mode the BA thread merges itself and this only waits). No-op when none.
  void MergeGlobalBA();
  // Stops the thread after the queue is processed; a running global BA finishes unmerged.
  void Shutdown();

  void SetLoopObserver(Observer observer);
  // Free-running mode: detection, correction and the merge of a global BA then run only while
  // this local mapping is between keyframes, so that no local BA solving on copies writes stale
  // poses over a correction (ORB-SLAM stops local mapping for it). Must outlive this object's
  // threads; null (the default) for none.
  void SetLocalMapping(LocalMapping* mapping) { mapping_ = mapping; }
  std::vector<LoopRecord> Loops() const;
  LoopClosingStats Stats() const;

 private:
  struct Hypothesis;
  struct Verified;
  struct GlobalBAJob;
  struct Detection;

  void Run();
  void ProcessEarly(const std::shared_ptr<KeyFrame>& kf);
  // Under the map lock.
  Detection DetectLocked(const std::shared_ptr<KeyFrame>& kf);
  std::optional<Verified> VerifyCandidates(const std::shared_ptr<KeyFrame>& kf, size_t* verified,
                                           size_t* rejected);
  void CloseLocked(const std::shared_ptr<KeyFrame>& kf, const Detection& d,
                   std::vector<LoopEvent>* events, std::shared_ptr<GlobalBAJob>* new_job);
  void StartGlobalBALocked(const std::shared_ptr<KeyFrame>& kf, const LoopEvent& event,
                           std::shared_ptr<GlobalBAJob>* new_job);
  void Launch(const std::shared_ptr<GlobalBAJob>& new_job, const std::vector<LoopEvent>& events);
  std::vector<std::shared_ptr<KeyFrame>> DetectCandidates(const std::shared_ptr<KeyFrame>& kf);
  std::optional<Verified> VerifyCandidate(const std::shared_ptr<KeyFrame>& kf,
                                          const std::shared_ptr<KeyFrame>& candidate);
  bool RefineHypothesis(const std::shared_ptr<KeyFrame>& kf, Hypothesis* h);
  bool PlausibleCorrection(const std::shared_ptr<KeyFrame>& kf,
                           const std::shared_ptr<KeyFrame>& loop_kf, const geometry::SE3& T_cw_hat);
  void Correct(const std::shared_ptr<KeyFrame>& kf, const Verified& v, LoopEvent* event,
               LoopRecord* record);
  void MergeLocked(GlobalBAJob& job, std::vector<LoopEvent>* events);  // under the map lock
  void Publish(const std::vector<LoopEvent>& events);
  // The map lock, taken while local mapping is idle (free-running mode with SetLocalMapping).
  std::unique_lock<std::mutex> LockMapWithMappingIdle();

  LoopClosingOptions options_;
  Map& map_;
  KeyFrameDatabase& database_;
  LocalMapping* mapping_ = nullptr;

  mutable std::mutex queue_mutex_;
  std::condition_variable queue_cv_, idle_cv_, detected_cv_;
  std::deque<std::pair<std::shared_ptr<KeyFrame>, bool>> queue_;  // (keyframe, early)
  bool busy_ = false, stop_ = false, finished_ = false;
  std::shared_ptr<KeyFrame> early_kf_;  // BeginKeyFrame's, until its correction may go ahead
  bool early_detected_ = false, early_released_ = false;

  // Touched by the loop thread (or ProcessKeyFrame's caller) only.
  std::unique_ptr<Hypothesis> hypothesis_;
  std::set<std::pair<uint64_t, uint64_t>> loop_edges_;  // (smaller id, larger id)
  std::optional<uint64_t> last_loop_kf_;

  mutable std::mutex state_mutex_;  // records_, stats_, observer_
  std::vector<LoopRecord> records_;
  LoopClosingStats stats_;
  Observer observer_;

  std::shared_ptr<GlobalBAJob> active_job_;  // guarded by the map mutex
  std::mutex gba_mutex_;  // guards jobs_; never taken while holding the map mutex
  std::vector<std::shared_ptr<GlobalBAJob>> jobs_;  // started, not yet joined
  std::thread thread_;
};

}  // namespace hsdslam::sparse
