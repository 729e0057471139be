// The hybrid sparse-dense system of the paper. Per frame, the sparse (ORB-SLAM-style RGB-D)
// tracker gives a pose; that pose starts the dense (ElasticFusion-style) frame-to-model alignment,
// and the refined pose fuses the frame into the surfel map. Each sparse loop closure - the
// keyframes' poses before and after the correction - becomes surface-to-surface constraints on a
// deformation graph that bends the dense map into place. The halves exchange only 6-DoF poses and
// loop pose pairs; neither includes the other, this module composes them.
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <deque>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <opencv2/core.hpp>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "dense/deformation_graph.h"
#include "dense/dense_slam.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "sparse/sparse_slam.h"

namespace hsdslam::pipeline {

// The graph for sparse loop events: one constraint set per loop holds every keyframe's depth
// samples (thousands of points over hundreds of metres, not EF's 50 fern points), and the dense
// poses they start from differ from the sparse ones by centimetres, which no smooth deformation
// fits exactly (with network depth: tens of centimetres at 40-80 m). So: nodes 5x denser than
// EF's, and acceptance on the mean error (5 cm, or a tenth of the error before) rather than on the
// total residual, which grows with the number of constraints.
dense::DeformationGraphOptions LoopDeformationOptions();

// The dense options of the hybrid system: DenseSlamOptions with fuse_at_caller_pose and
// refine_only_if_lower_cost on (HybridSlamOptions::Check() rejects either off).
dense::DenseSlamOptions HybridDenseOptions();
// The sparse tracker's defaults, but a loop's global BA merged 20 frames after the loop keyframe:
// the dense map is fused at the poses until then, and a later merge left more of the second lap
// fused at poses the global BA then moves (`gt` on the default loop: map accuracy 0.089 m at 20,
// 0.129 m at 100; docs/BENCHMARKS.md, "Global BA").
sparse::SparseSlamOptions HybridSparseOptions();

// The paper's configurations on one system:
//   kO      the dense map is fused at the sparse poses (no dense tracking);
//   kH      the sparse pose starts the dense alignment; sparse loops re-anchor the dense tracking
//           but do not bend the map;
//   kHL     kH, and sparse loops bend the map through the deformation graph (the full system);
//   kDense  the dense half alone (ElasticFusion: its own tracking), no sparse tracker;
//   kSparse the sparse tracker alone, no map.
enum class HybridMode { kO, kH, kHL, kDense, kSparse };
std::string HybridModeName(HybridMode mode);  // "O", "H", "H+L", "dense", "sparse"
// Parses a name of HybridModeName (case-insensitive, "HL" too); nullopt when unknown.
std::optional<HybridMode> ParseHybridMode(const std::string& name);

// See HybridSlamOptions::settle_on_final_poses.
enum class SettleOnFinalPoses { kNever, kWhenMostlySparse, kAlways };
// See HybridSlamOptions::settled_refinement.
enum class SettledRefinement { kDrop, kKeep };

struct HybridSlamOptions {
  HybridMode mode = HybridMode::kHL;
  sparse::SparseSlamOptions sparse = HybridSparseOptions();
  // A dense refinement that moves the sparse pose further than the tracker's jump limits
  // (dense.tracker.max_*_jump_*) counts as failed, and the frame is fused at the sparse pose.
  dense::DenseSlamOptions dense = HybridDenseOptions();
  dense::DeformationGraphOptions deformation = LoopDeformationOptions();
  // A sparse loop's bend passes with a mean constraint error after of up to this fraction of the
  // mean camera range of the keyframe depth samples, where that exceeds
  // deformation.max_mean_error_after (0 = off). A pose error of angle a moves a sample at range r
  // by a r, and depth noise grows with range: 0.005 is the error of a 0.3 deg rotation. Outdoors
  // (samples at tens of metres) it admits bends that removed most of the error, which the 5 cm
  // floor refused; indoors (2-3 m) the floor still rules.
  double loop_error_per_range = 0.005;
  // false: a sparse loop only re-anchors the dense tracking (the map is not bent); mode kH
  // implies it.
  bool deform_on_loops = true;
  // Depth samples kept per keyframe for loop constraints (a grid of cols x rows cells, one valid
  // pixel each).
  int constraint_grid_cols = 4;
  int constraint_grid_rows = 3;
  // At Finish, the sparse side's final poses (after the local and global BAs that came after a
  // frame was fused) may carry over: (H+L) the map is bent onto the final keyframe poses like a
  // loop; each frame's pose becomes its final sparse pose (what it keeps of its dense
  // refinement: settled_refinement).
  // kWhenMostlySparse does so when at most half the frames were refined by the dense alignment:
  // the trajectory is then the sparse tracker's, and its final poses are better than its online
  // ones (network depth on the loop render: ATE 0.738 -> 0.364 m). Where the dense alignment
  // refines most frames its poses are the better ones, and pulling them onto the sparse
  // keyframes made them worse (7-Scenes 0.0248 -> 0.0456 m; docs/BENCHMARKS.md).
  SettleOnFinalPoses settle_on_final_poses = SettleOnFinalPoses::kWhenMostlySparse;
  // What a settled frame keeps of its dense refinement. kDrop: the frame takes its final sparse
  // pose (also where the map bend passed). When few frames were refined, the refinements were
  // measured against a map of the same depth, and they moved the frames away from the truth:
  // predicted depth on the loop render, 152 of 927 frames refined, moved 0.18 m on average from
  // their final sparse poses; dropping them took ATE 0.364 -> 0.356 m and t_rel 0.39 -> 0.32 %
  // (docs/BENCHMARKS.md). kKeep: the poses follow a bend that passed; where it did not (or in
  // O and H), the final sparse pose times the frame's refinement.
  SettledRefinement settled_refinement = SettledRefinement::kDrop;
  void Check() const;
};

// Depth samples of one keyframe, for the constraints of later loops.
struct KeyFrameSamples {
  int dense_time = 0;                  // the dense frame number it was fused at (the surfels' time)
  std::vector<Eigen::Vector3d> p_cam;  // depth samples in its camera frame
  // The same samples where the dense map holds them: placed at the keyframe's dense pose, then
  // bent point by point with the map (as its surfels are; bending the pose instead moves far
  // samples differently from the surfels around them).
  std::vector<Eigen::Vector3d> p_dense;
  static KeyFrameSamples At(int dense_time, const geometry::SE3& T_dense_cam,
                            std::vector<Eigen::Vector3d> p_cam);
  void Bend(const dense::DeformationGraph& graph);
};

// The options a sparse loop's bend runs with: options.deformation, its error gate raised to
// options.loop_error_per_range times the mean camera range of the keyframes' depth samples.
dense::DeformationGraphOptions LoopBendOptions(const HybridSlamOptions& options,
                                               const std::map<size_t, KeyFrameSamples>& samples);

// Surface-to-surface constraints of one sparse loop: every keyframe's depth samples, from where
// the dense map holds them (p_dense) to where the corrected sparse pose puts them, mapped
// into the dense world by T_dense_sparse. Keyframes without samples are skipped.
std::vector<dense::DeformationConstraint> LoopConstraints(
    const std::map<uint64_t, geometry::SE3>& T_sparse_kf_by_id,
    const std::map<uint64_t, size_t>& frame_of_keyframe,
    const std::map<size_t, KeyFrameSamples>& samples_by_frame, const geometry::SE3& T_dense_sparse);

// Which pose a frame got.
enum class PoseSource {
  kDense,      // refined by the dense alignment from the sparse pose
  kSparse,     // the sparse pose (in the dense world)
  kDenseOnly,  // the dense tracker's own, from its motion prior (no sparse pose)
  kNone,       // no side had a pose: the last pose is repeated
};
std::string PoseSourceName(PoseSource s);  // "dense", "sparse", "dense-only", "none"

// Why it got that pose.
enum class PoseReason {
  kRefined,         // the refinement passed the gates and lowered the joint cost
  kCostNotLower,    // the refinement did not lower the joint cost of the sparse pose
  kTrackingFailed,  // the refinement failed a gate (dense.tracking.why says which)
  kFirstFrame,      // the first frame of the map is placed at the sparse pose
  kNoDepth,         // no valid depth: nothing to align (nothing fused)
  kRepeatedDepth,   // a repeated depth frame: nothing aligned or fused
  kModeO,           // mode O: fused at the sparse pose without alignment
  kModeSparse,      // mode sparse: no map
  kModeDense,       // mode dense: the dense tracker alone, by design
  kSparseLost,      // the sparse tracker had no pose: dense tracking carried on alone
  kTied,            // the sparse tracker's first pose (late start): the worlds were tied here
  kAwaitingMap,     // a loaded map: no sparse pose in it yet (relocalisation), nothing fused
  kLocalLoop,       // a dense local loop bent the map onto an older pass; the pose moved with it
};
std::string PoseReasonName(PoseReason r);

struct HybridFrameResult {
  size_t index = 0;
  double timestamp = 0;
  sparse::FrameResult sparse;
  dense::DenseFrameResult dense;
  geometry::SE3 T_world_cam;  // the system's pose (dense world)
  PoseSource pose_source = PoseSource::kNone;
  PoseReason pose_reason = PoseReason::kNoDepth;
  int loops_applied = 0;  // sparse loop events handled at this frame
  // The dense refinement as a motion of the sparse pose's camera (T_sparsecam_cam: identity when
  // the sparse pose was used), for frames with a sparse pose; see settle_on_final_poses.
  std::optional<geometry::SE3> T_sparsecam_cam;
  double ms_sparse = 0, ms_dense = 0, ms_loop = 0;
};

// One sparse loop as the dense side handled it.
enum class LoopOutcome {
  kDeformed,
  kDeformationOff,  // the mode (or --no-deform) keeps loops off the map
  kNoSamples,       // no keyframe has depth samples to constrain
  kNoGraph,         // the map could not give a deformation graph
  kRejected,        // the graph's optimisation did not pass its checks
};
std::string LoopOutcomeName(LoopOutcome outcome);

struct HybridLoopRecord {
  size_t frame_index = 0;  // the frame at which it was handled
  size_t loop_keyframe_frame = 0, matched_frame = 0;
  sparse::LoopEvent::Stage stage = sparse::LoopEvent::Stage::kEssentialGraph;
  LoopOutcome outcome = LoopOutcome::kDeformationOff;
  std::string detail;  // why, when not deformed
  bool deformed() const { return outcome == LoopOutcome::kDeformed; }
  size_t constraints = 0, nodes = 0;
  double mean_error_before_m = 0, mean_error_after_m = 0;
  double ms = 0;
};

class HybridSlam {
 public:
  // See sparse::SparseSlam for baseline and vocabulary.
  HybridSlam(const geometry::PinholeCamera& camera, double baseline,
             std::shared_ptr<const sparse::Vocabulary> vocabulary, HybridSlamOptions options);
  ~HybridSlam();
  HybridSlam(const HybridSlam&) = delete;
  HybridSlam& operator=(const HybridSlam&) = delete;

  // image: CV_8UC3 BGR (or CV_8UC1); gray: CV_8UC1; depth: CV_32FC1 metres, 0 = invalid.
  // `prepared`: this frame's PrepareSparse, if the caller ran it (e.g. on another thread).
  HybridFrameResult Process(const cv::Mat& image, const cv::Mat& gray, const cv::Mat& depth,
                            size_t index, double timestamp,
                            std::optional<sparse::PreparedFrame> prepared = std::nullopt);
  // The sparse side's work on a frame that reads no map (sparse::SparseSlam::Prepare): may run
  // beside Process, one call at a time. None in dense mode (no sparse side).
  std::optional<sparse::PreparedFrame> PrepareSparse(const cv::Mat& gray, const cv::Mat& depth,
                                                     size_t index, double timestamp) const;
  void Finish();

  // Saved maps (a folder): sparse.map, surfels.map and hybrid.map (how the dense world sits in the
  // sparse one). SaveMap after Finish(). LoadMap before the first frame: the sparse tracker
  // relocalises into its map, and the dense map waits for that first pose, then continues (or,
  // with `localize`, only tracks). Mode dense cannot load (nothing relocalises it). Both throw
  // io::IoError naming the file.
  void SaveMap(const std::filesystem::path& dir) const;
  void LoadMap(const std::filesystem::path& dir, bool localize);

  // The system's pose of every processed frame, in processing order.
  const std::vector<HybridFrameResult>& Results() const { return results_; }
  std::vector<geometry::SE3> Poses() const;
  const std::vector<HybridLoopRecord>& Loops() const { return loops_; }
  // The map's deformation onto the final keyframe poses at Finish (settle_on_final_poses, H+L).
  const std::optional<HybridLoopRecord>& FinalPosesDeformation() const { return settle_; }
  // Frames whose pose was re-expressed on their final sparse pose at Finish (0: not settled).
  size_t SettledFrames() const { return settled_frames_; }
  const dense::SurfelMap& map() const { return dense_->map(); }
  const dense::DenseSlam& dense() const { return *dense_; }
  const sparse::SparseSlam& sparse() const { return *sparse_; }
  const HybridSlamOptions& options() const { return options_; }

 private:
  std::vector<sparse::LoopEvent> TakeLoopEvents();
  void HandleLoop(const sparse::LoopEvent& event, size_t frame_index, HybridLoopRecord* record);
  // See HybridSlamOptions::settle_on_final_poses.
  void Settle();
  // Keeps the dense tracking consistent after the sparse world jumped between the last two
  // frames (a loop correction that was not, or could not be, applied to the map).
  void Reanchor(const geometry::SE3& T_sparse_cam_now);
  // The dense half of a frame, and which pose the frame gets (see PoseSource, PoseReason).
  void ProcessDense(const cv::Mat& image, const cv::Mat& depth, bool try_local_loop,
                    HybridFrameResult* res);
  // The map was bent by `graph`: the poses and keyframe samples kept so far follow it.
  void BendKept(const dense::DeformationGraph& graph);
  // A dense local loop bent the map: bend the poses kept so far with it and re-tie the worlds.
  void FollowLocalLoop(const dense::DeformationGraph& graph, HybridFrameResult* res);
  // Mode sparse: the sparse pose, or the last one.
  void ProcessSparseOnly(HybridFrameResult* res);
  std::vector<Eigen::Vector3d> SampleDepth(const cv::Mat& depth) const;

  HybridSlamOptions options_;
  geometry::PinholeCamera camera_;
  std::unique_ptr<sparse::SparseSlam> sparse_;
  std::unique_ptr<dense::DenseSlam> dense_;
  // Dense world <- sparse world: identity when both start at the same frame; tied at the sparse
  // tracker's first pose when it starts later; re-anchored on loop corrections.
  geometry::SE3 T_dense_sparse_;
  bool worlds_tied_ = false;
  bool settled_ = false;
  size_t settled_frames_ = 0;  // frames re-expressed on their final sparse poses
  std::optional<HybridLoopRecord> settle_;
  std::optional<geometry::SE3> last_sparse_, prev_sparse_;  // of the last two frames with a pose
  std::map<size_t, KeyFrameSamples> keyframe_samples_;      // by frame index
  // Keyframes of a loaded map: their frame numbers are another run's and they have no samples.
  std::set<uint64_t> loaded_keyframes_;
  std::vector<HybridFrameResult> results_;
  std::vector<HybridLoopRecord> loops_;
  std::mutex events_mutex_;
  std::deque<sparse::LoopEvent> events_;
};

}  // namespace hsdslam::pipeline
