// The frame loop under every tracking command: loads each frame and its depth, drives a SLAM
// system through one interface, and writes the outputs as it goes, so that a crash or Ctrl-C keeps
// what was done:
//   frames.csv             one row per frame, flushed per frame: status, timing, system columns
//   trajectory_online.tum  each frame's pose as estimated at that frame (not lost), flushed
//   trajectory.tum         final poses (after every later optimisation), lost frames left out
//   trajectory.kitti       one line per frame of the range (see WriteKittiLines for the gaps)
//   summary.json           counts, latency (median, p99, slowest frame), ATE/t_rel vs ground truth
// plus whatever the system writes itself (maps, keyframes, loops).
#pragma once

#include <any>
#include <atomic>
#include <cstddef>
#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "depth/depth_source.h"
#include "geometry/se3.h"
#include "io/sequence.h"
#include "io/trajectory.h"

namespace hsdslam::pipeline {

// What became of one frame.
enum class FrameStatus {
  kTracked,      // a pose from tracking
  kRelocalised,  // a pose from relocalisation after the system was lost
  kLost,         // no trusted pose (before initialisation, or tracking failed)
  kSkipped,      // not processed: unreadable, or a repeated sensor frame the system ignored
  kDenseOnly,    // hybrid: the sparse side had no pose, dense tracking alone gave one
};
std::string_view FrameStatusName(FrameStatus s);

// A system's account of one frame.
struct FrameReport {
  FrameStatus status = FrameStatus::kLost;
  std::optional<geometry::SE3> T_world_cam;  // as estimated now; may exist for a lost frame
  double process_ms = 0;                     // the system's own time for the frame
  std::vector<std::string> columns;          // values of SlamSystem::Columns(), no commas
  std::vector<std::string> warnings;         // bad input noticed on this frame
};

// One frame's final pose.
struct FinalPose {
  size_t index = 0;
  double timestamp = 0;
  geometry::SE3 T_world_cam;
  bool lost = false;  // a pose the system carried through a lost frame (left out of TUM/ATE)
};

// The poses of the frames that were not lost, as a TUM trajectory (ORB-SLAM3 leaves lost
// frames out of its TUM files).
io::Trajectory TrackedTrajectory(const std::vector<FinalPose>& poses);

// The interface every system (sparse, dense, hybrid) offers the runner.
class SlamSystem {
 public:
  virtual ~SlamSystem() = default;
  // Names of the system's own frames.csv columns.
  virtual std::vector<std::string> Columns() const = 0;
  // depth: CV_32FC1 metres aligned with the frame (0 = none), or empty when the source had none.
  virtual FrameReport Process(const io::Frame& frame, const cv::Mat& depth) = 0;
  // Optional split of Process: Prepare does the part of a frame's work that reads no state of the
  // system (the sparse tracker's feature extraction), so the runner can call it on its loading
  // thread for the next frame while Process runs, one frame at a time and in frame order; then
  // ProcessPrepared finishes the frame with its result and gives what Process would. An empty
  // result (the default) means nothing was prepared.
  virtual std::any Prepare(const io::Frame& frame, const cv::Mat& depth) const;
  virtual FrameReport ProcessPrepared(const io::Frame& frame, const cv::Mat& depth,
                                      std::any prepared);
  // Waits for background work (local mapping, loop closing) to settle.
  virtual void Finish() = 0;
  // Every frame that has a pose, in processing order, after all optimisation.
  virtual std::vector<FinalPose> FinalTrajectory() const = 0;
  // The system's own output files, and its figures added to the summary.
  virtual void WriteOutputs(const std::filesystem::path& out, nlohmann::json* summary) const = 0;
  // Writes the system's maps into the folder `dir` (sparse.map, surfels.map); io::IoError.
  virtual void SaveMap(const std::filesystem::path& dir) const;
  // Before the first frame: continues from the maps in `dir`; with `localize` only tracks against
  // them. io::IoError for a bad map, std::invalid_argument where the system cannot.
  virtual void LoadMap(const std::filesystem::path& dir, bool localize);
};

struct SequenceRunnerOptions {
  std::filesystem::path out;
  size_t first = 0;
  size_t frames = 0;               // 0: to the end of the sequence
  bool progress = true;            // a progress line on stderr every 10 %
  // Load and compute the depth of the next frame on a second thread while the system processes
  // this one. The outputs are the same either way (the depth source is called in frame order).
  bool prefetch = true;
  std::filesystem::path save_map;  // folder the maps are saved to at the end (empty: none)
  std::filesystem::path load_map;  // folder of maps to continue from (empty: a new map)
  bool localize = false;           // track against the loaded map without changing it
  // Called after every `refresh_every` frames (0: never) with the number done, e.g. to rewrite a
  // viewer page from the files written so far; not called at the end (the caller has the
  // summary then).
  size_t refresh_every = 0;
  std::function<void(size_t frames_done)> on_refresh;
  void Check() const;  // throws std::invalid_argument
};

// The frame range [first, end) of `seq`; throws for an empty sequence or `first` past its end.
size_t CheckedEndFrame(const io::Sequence& seq, size_t first, size_t frames);

class SequenceRunner {
 public:
  SequenceRunner(const io::Sequence& seq, depth::DepthSource& depth, SequenceRunnerOptions options);

  // Runs the range through `system`; stops after the current frame once `*stop` is true (then
  // still writes every output, with "interrupted": true). Returns the summary it wrote.
  nlohmann::json Run(SlamSystem& system, const std::atomic<bool>* stop = nullptr);

 private:
  const io::Sequence& seq_;
  depth::DepthSource& depth_;
  SequenceRunnerOptions options_;
};

// The depth a system may use: `depth` unchanged when it is CV_32FC1 of the frame's size with only
// finite values; non-finite and negative values set to 0 (no depth); empty, with a warning, when
// its size or type does not match.
cv::Mat SanitiseDepth(const cv::Mat& depth, const cv::Size& image_size,
                      std::vector<std::string>* warnings);

// ATE (SE3) and KITTI t_rel of the poses against the sequence's ground truth, as summary fields;
// empty without at least 3 frames with ground truth. Lost poses are left out.
nlohmann::json EvaluateAgainstGroundTruth(const io::Sequence& seq,
                                          const std::vector<FinalPose>& poses);

}  // namespace hsdslam::pipeline
