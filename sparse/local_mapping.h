// Local mapping (ORB-SLAM3 LocalMapping): keyframe insertion, recent map point culling,
// triangulation with covisible keyframes, fusion of duplicates, local BA, keyframe culling. Runs in
// its own thread, or inside InsertKeyFrame when `synchronous` is set. Either way a run is
// reproducible when the caller waits for WaitUntilIdle() before it touches the map again (what
// SparseSlam does in its default deterministic mode). In `staged` mode the caller may also go on
// after WaitUntilMapUpdated(): the map edits are done and the local BA solves on a copy, and its
// result (with keyframe culling and the hand-over to the loop closer) is written back only inside
// the caller's next WaitUntilIdle(), so a run stays reproducible while tracking overlaps the solve.
#pragma once

#include <atomic>
#include <condition_variable>
#include <deque>
#include <functional>
#include <list>
#include <memory>
#include <mutex>
#include <thread>

#include "sparse/keyframe_database.h"
#include "sparse/map.h"
#include "sparse/optimizer.h"

namespace hsdslam::sparse {

struct LocalMappingOptions {
  bool synchronous = false;           // no thread: InsertKeyFrame processes the keyframe itself
  int triangulation_neighbours = 10;  // best covisible keyframes used for new points (RGB-D)
  int fuse_neighbours = 10;           // first ring of SearchInNeighbors (second ring: 20 each)
  LocalBAOptions ba;                  // window bounds and iterations of each local BA
  bool local_ba = true;
  // Deterministic overlap (see the header comment); InterruptBA() is then ignored, since where a
  // solve stopped would depend on timing. Needs the thread (not `synchronous`) and no BA time
  // budget.
  bool staged = false;
  bool keyframe_culling = true;
  double redundancy_ratio = 0.9;  // a keyframe goes when > 90% of its close points are seen
  int redundancy_observers = 3;   // by more than this many other keyframes
  void Check() const;
};

struct LocalMappingStats {
  size_t keyframes_processed = 0;
  size_t points_triangulated = 0;
  size_t points_culled = 0;
  size_t points_fused = 0;
  size_t keyframes_culled = 0;
  size_t local_ba_runs = 0;
  size_t local_ba_aborted = 0;
  // The largest local BA so far (optimised and fixed keyframes, observations): with the window
  // bounds these stay flat however large the map grows.
  int max_ba_keyframes = 0, max_ba_fixed_keyframes = 0, max_ba_observations = 0;
  double last_process_ms = 0.0;
  // Summed wall time per step (ms): map edits before the BA (new keyframe, point culling,
  // triangulation, fusion), the BA solve, and the write-back with keyframe culling.
  double edit_ms = 0.0, ba_ms = 0.0, apply_ms = 0.0;
};

class LocalMapping {
 public:
  // Receives every keyframe once local mapping is done with it (the loop closer's entry point).
  using KeyFrameObserver = std::function<void(const std::shared_ptr<KeyFrame>&)>;
  // Loop detection beside the BA's solve: `begin` is called once a keyframe's map edits are done
  // and its BA is about to solve on a copy, `wait` before that result is written back, so the
  // detector reads the map as the edits left it while nothing writes it. Only for callers that
  // touch the map only after WaitUntilIdle() (deterministic, not staged). With hooks set, the
  // observer also receives a keyframe culled meanwhile (the detector waits for it).
  struct DetectionHooks {
    std::function<void(const std::shared_ptr<KeyFrame>&)> begin;
    std::function<void()> wait;
  };

  LocalMapping(const LocalMappingOptions& options, Map& map, KeyFrameDatabase& database);
  ~LocalMapping();
  LocalMapping(const LocalMapping&) = delete;
  LocalMapping& operator=(const LocalMapping&) = delete;

  // Queues a keyframe (already in the map) for processing; in synchronous mode processes it
  // before returning. The caller must not hold the map mutex.
  void InsertKeyFrame(const std::shared_ptr<KeyFrame>& kf);
  // True while nothing is being processed (the tracker's "local mapping idle").
  // Staged: false from InsertKeyFrame until the write-back, at frames fixed by the caller.
  bool AcceptKeyFrames() const { return accept_.load(); }
  size_t KeyFramesInQueue() const;
  // Asks a running local BA to stop early (the tracker wants to insert a keyframe); ignored when
  // staged.
  void InterruptBA() {
    if (!options_.staged) abort_ba_.store(true);
  }
  // Blocks until the queue is empty and the current keyframe is processed (staged: lets a solved
  // BA be written back first).
  void WaitUntilIdle();
  // Staged mode: blocks until the queue is empty and the current keyframe's map edits are done
  // (its BA may still be solving on a copy). Otherwise the same as WaitUntilIdle().
  void WaitUntilMapUpdated();

  // Stops the thread after the queued keyframes are processed.
  void Shutdown();
  void SetKeyFrameObserver(KeyFrameObserver observer);
  void SetDetectionHooks(DetectionHooks hooks);  // throws std::logic_error when staged
  LocalMappingStats Stats() const;

 private:
  void Run();
  void Process(const std::shared_ptr<KeyFrame>& kf);
  void ProcessNewKeyFrame(const std::shared_ptr<KeyFrame>& kf);
  void MapPointCulling(const std::shared_ptr<KeyFrame>& kf);
  void CreateNewMapPoints(const std::shared_ptr<KeyFrame>& kf);
  void SearchInNeighbors(const std::shared_ptr<KeyFrame>& kf);
  void KeyFrameCulling(const std::shared_ptr<KeyFrame>& kf);
  void LocalBA(const std::shared_ptr<KeyFrame>& kf);
  void MarkMapUpdated();
  void WaitForApply();
  void HandOver(const std::shared_ptr<KeyFrame>& kf);
  void RecordStats(const LocalBAStats& ba, double edit_ms, double ba_ms, double apply_ms,
                   double total_ms);
  bool HasNewKeyFrames() const;

  LocalMappingOptions options_;
  Map& map_;
  KeyFrameDatabase& database_;
  KeyFrameObserver observer_;
  DetectionHooks hooks_;  // guarded by queue_mutex_

  mutable std::mutex queue_mutex_;
  std::condition_variable queue_cv_, idle_cv_;
  std::deque<std::shared_ptr<KeyFrame>> queue_;
  bool busy_ = false;
  bool map_updated_ = true;     // staged: the current keyframe's map edits are done
  bool apply_allowed_ = false;  // staged: the caller is waiting in WaitUntilIdle()
  bool stop_ = false;
  std::atomic<bool> accept_{true};
  std::atomic<bool> abort_ba_{false};

  std::list<std::shared_ptr<MapPoint>> recent_points_;  // touched only by the mapping thread
  mutable std::mutex stats_mutex_;
  LocalMappingStats stats_;
  std::thread thread_;
};

}  // namespace hsdslam::sparse
