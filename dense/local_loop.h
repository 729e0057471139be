// ElasticFusion's local loop closure (Whelan et al., IJRR 2016, section 5.2): when the camera comes
// back to surfaces it left long enough ago for them to be inactive, the active model prediction
// at the current pose is registered against the inactive one with the frame-to-model tracker. A
// registration that passes the gates either bends the recent (active) map onto the old one
// through a deformation graph, old geometry pinned, or, when the two already agree, merely
// reactivates the old surfels; either way fusion then merges the new pass into the old one
// instead of doubling the surface.
#pragma once

#include <string>
#include <vector>

#include "dense/deformation_graph.h"
#include "dense/frame_to_model_tracker.h"
#include "dense/fusion.h"
#include "dense/prediction.h"
#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"

namespace hsdslam::dense {

struct LocalLoopOptions {
  bool enabled = false;
  int every_n_frames = 1;  // try on every Nth frame (EF: every frame)
  // The inactive prediction must cover this share of the image before a registration is tried
  // (a few stray old surfels in view are no loop).
  float min_inactive_coverage = 0.15f;
  // Registration gates (EF: icpCountThresh 35000 of 640x480 = 11 % of the pixels, a tight
  // covariance and residual). The residual is the tracker's whitened RMS, so it reads in the
  // depth source's sigmas.
  float min_inlier_fraction = 0.11f;
  float max_icp_rms_sigma = 3.0f;
  double max_cov_diag = 1e-3;
  float max_translation_m = 0.5f;  // a larger jump is no local drift
  float max_rotation_deg = 10.0f;
  int grid_step_px = 20;  // constraint sampling grid (EF: 20 px)
  // Photometric weight of the registration (EF registers with ICP and RGB; model colours against
  // model colours). 0: on the default loop with exact depth 0.1 made the map worse (BENCHMARKS).
  float w_rgb = 0.0f;
  // Below this mean correction of the point constraints the passes already agree: reactivate,
  // do not bend (EF always bends; a bend of millimetres only costs time).
  double min_correction_m = 0.01;
  DeformationGraphOptions graph = LocalLoopGraphOptions();
  void Check() const;
  // A graph as dense as the sparse loops' (a node per 1000 surfels) whose acceptance reads the
  // point constraints against the pins: the mean error after must fall to 0.02 m or to 30 % of
  // the error before; the total cost is not gated (it grows with the constraint count).
  static DeformationGraphOptions LocalLoopGraphOptions();
};

enum class LocalLoopOutcome {
  kNotTried,            // disabled, not this frame, or the frame was not fused
  kNoInactiveModel,     // too little inactive surface in view
  kRegistrationFailed,  // the active-to-inactive alignment failed a gate
  kAligned,             // the passes agree: old surfels reactivated, nothing bent
  kDeformed,            // the map was bent onto the old surface and the old surfels reactivated
  kRejected,            // the deformation graph's acceptance test failed; nothing changed
};
std::string LocalLoopOutcomeName(LocalLoopOutcome o);

struct LocalLoopResult {
  LocalLoopOutcome outcome = LocalLoopOutcome::kNotTried;
  std::string detail;
  double inactive_coverage = 0.0;  // share of the image
  TrackingResult registration;     // T_world_cam: where the active model belongs
  size_t constraints = 0;          // point constraints (as many pins again)
  double correction_m = 0.0;       // mean |target - source| of the point constraints
  DeformationResult deformation;
  size_t reactivated = 0;
  double ms = 0.0;
};

// The model prediction as a live frame for the tracker (depth from the rendered vertices).
InputFrame PredictionAsInput(const ModelPrediction& prediction,
                             const geometry::PinholeCamera& camera,
                             const PreprocessOptions& options);

// Constraints on a grid of the image: where the active prediction has a vertex and the inactive
// one a surfel, the active point moves from where the map has it (T_world_cam) to where the
// registration puts it (T_world_registered), deformed at time `now` (EF; the surfels' creation
// times would be wrong for reactivated ones); the inactive point is pinned
// at its own time, so that the old surface stays put.
std::vector<DeformationConstraint> LocalLoopConstraints(const ModelPrediction& active,
                                                        const ModelPrediction& inactive,
                                                        const geometry::SE3& T_world_cam,
                                                        const geometry::SE3& T_world_registered,
                                                        int now, int grid_step_px,
                                                        double* mean_correction_m);

// The tracker options of the registration: the tracking options with the loop's gates.
TrackerOptions LocalLoopTrackerOptions(const TrackerOptions& tracking,
                                       const LocalLoopOptions& loop);

// Marks every surfel the prediction shows as seen at `now` (active again); returns how many.
size_t ReactivateSeen(const ModelPrediction& prediction, int now, SurfelMap* map);

}  // namespace hsdslam::dense
