// Local mapping (ORB-SLAM3 LocalMapping): keyframe insertion, recent map point culling,
// triangulation with covisible keyframes, fusion of duplicates, local BA, keyframe culling. Runs in
// its own thread, or inside InsertKeyFrame when `synchronous` is set. Either way a run is
// reproducible when the caller waits for WaitUntilIdle() before it touches the map again (what
// SparseSlam does in its default deterministic mode).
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

namespace hsdslam::sparse {

struct LocalMappingOptions {
  bool synchronous = false;  // no thread: InsertKeyFrame processes the keyframe itself
  int triangulation_neighbours = 10;  // best covisible keyframes used for new points (RGB-D)
  int fuse_neighbours = 10;           // first ring of SearchInNeighbors (second ring: 20 each)
  int ba_iterations = 10;
  bool local_ba = true;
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
  double last_process_ms = 0.0;
};

class LocalMapping {
 public:
  // Receives every keyframe once local mapping is done with it (the loop closer's entry point).
  using KeyFrameObserver = std::function<void(const std::shared_ptr<KeyFrame>&)>;

  LocalMapping(const LocalMappingOptions& options, Map& map, KeyFrameDatabase& database);
  ~LocalMapping();
  LocalMapping(const LocalMapping&) = delete;
  LocalMapping& operator=(const LocalMapping&) = delete;

  // Queues a keyframe (already in the map) for processing; in synchronous mode processes it
  // before returning. The caller must not hold the map mutex.
  void InsertKeyFrame(const std::shared_ptr<KeyFrame>& kf);
  // True while nothing is being processed (the tracker's "local mapping idle").
  bool AcceptKeyFrames() const { return accept_.load(); }
  size_t KeyFramesInQueue() const;
  // Asks a running local BA to stop early (the tracker wants to insert a keyframe).
  void InterruptBA() { abort_ba_.store(true); }
  // Blocks until the queue is empty and the current keyframe is processed.
  void WaitUntilIdle();
  // Stops the thread after the queued keyframes are processed.
  void Shutdown();
  void SetKeyFrameObserver(KeyFrameObserver observer);
  LocalMappingStats Stats() const;

 private:
  void Run();
  void Process(const std::shared_ptr<KeyFrame>& kf);
  void ProcessNewKeyFrame(const std::shared_ptr<KeyFrame>& kf);
  void MapPointCulling(const std::shared_ptr<KeyFrame>& kf);
  void CreateNewMapPoints(const std::shared_ptr<KeyFrame>& kf);
  void SearchInNeighbors(const std::shared_ptr<KeyFrame>& kf);
  void KeyFrameCulling(const std::shared_ptr<KeyFrame>& kf);
  bool HasNewKeyFrames() const;

  LocalMappingOptions options_;
  Map& map_;
  KeyFrameDatabase& database_;
  KeyFrameObserver observer_;

  mutable std::mutex queue_mutex_;
  std::condition_variable queue_cv_, idle_cv_;
  std::deque<std::shared_ptr<KeyFrame>> queue_;
  bool busy_ = false;
  bool stop_ = false;
  std::atomic<bool> accept_{true};
  std::atomic<bool> abort_ba_{false};

  std::list<std::shared_ptr<MapPoint>> recent_points_;  // touched only by the mapping thread
  mutable std::mutex stats_mutex_;
  LocalMappingStats stats_;
  std::thread thread_;
};

}  // namespace hsdslam::sparse
