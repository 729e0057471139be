#include "pipeline/options_json.h"

#include <stdexcept>

// One line per options struct: its fields, in declaration order. A field added to a struct must be
// added here too (options_json_test checks that the defaults survive a round trip).
namespace hsdslam::sparse {
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(OrbExtractorOptions, num_features, scale_factor, num_levels,
                                   ini_th_fast, min_th_fast, parallel_levels)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(TrackingOptions, fps, init_min_keypoints, init_min_depth_points,
                                   lost_timeout_s, bow_levels_up, motion_model_radius,
                                   local_map_radius, max_local_keyframes)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(LocalBAOptions, iterations, max_keyframes, max_fixed_keyframes,
                                   max_time_s)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(LocalMappingOptions, synchronous, triangulation_neighbours,
                                   fuse_neighbours, ba, local_ba, staged, keyframe_culling,
                                   redundancy_ratio, redundancy_observers)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(LoopClosingOptions, enabled, min_map_keyframes, num_candidates,
                                   min_keyframe_gap, min_bow_matches, ransac_iterations,
                                   ransac_min_inliers, min_projection_matches,
                                   min_optimised_inliers, min_final_matches, min_verify_matches,
                                   min_coincidences, max_drift_fraction, max_drift_slack_m,
                                   max_drift_deg_per_m, max_drift_slack_deg, global_ba_iterations,
                                   global_ba, deterministic, seed)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(SparseSlamOptions, orb, tracking, mapping, loops,
                                   global_ba_merge_frames, ba_lag_frames, loop_detection_beside_ba,
                                   th_depth, virtual_bf, depth_edge_threshold, depth_weight,
                                   deterministic)
}  // namespace hsdslam::sparse

namespace hsdslam::io {
NLOHMANN_JSON_SERIALIZE_ENUM(DepthNoiseKind,
                             {{DepthNoiseKind::kConstant, "constant"},
                              {DepthNoiseKind::kStructuredLight, "structured-light"},
                              {DepthNoiseKind::kStereo, "stereo"},
                              {DepthNoiseKind::kRelative, "relative"},
                              {DepthNoiseKind::kExact, "exact"},
                              {DepthNoiseKind::kFromSource, "from-source"}})
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(DepthNoiseModel, kind, c0, c1, c2, floor)
}  // namespace hsdslam::io

namespace hsdslam::dense {
NLOHMANN_JSON_SERIALIZE_ENUM(DegenerateDirections,
                             {{DegenerateDirections::kReject, "reject"},
                              {DegenerateDirections::kKeepInitial, "keep-initial"}})
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(SurfelMapOptions, block_size_m, c_stable, time_window)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(PreprocessOptions, min_depth, max_depth, bilateral_radius,
                                   bilateral_sigma_space_px, bilateral_sigma_range_m)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(FusionOptions, noise, gate_sigmas, association_dist_m,
                                   association_angle_rad, confidence_sigma, radial_normaliser_px,
                                   new_surfel_stride, unstable_timeout, free_space_margin_m,
                                   redundant_dist_factor, redundant_angle_rad)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(TrackerOptions, iterations, convergence_eps, icp_max_dist_m,
                                   icp_max_dist_rel, icp_max_angle_deg, noise, icp_huber_sigma,
                                   w_rgb, rgb_huber, rgb_max_depth_diff_m, rotation_prealign,
                                   filtered_live_vertices, min_inlier_fraction, min_inlier_share,
                                   max_icp_rms_sigma, require_lower_cost, max_cov_diag,
                                   early_refusal_cov_factor, early_refusal_jump_factor,
                                   min_relative_information, degenerate_directions,
                                   max_translation_jump_m, max_rotation_jump_deg)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(DeformationGraphOptions, k, node_every_n_surfels, max_nodes,
                                   candidate_window, w_rot, w_reg, w_con, max_iterations,
                                   num_threads, min_mean_error_before, max_mean_error_after,
                                   max_relative_error_after, max_total_cost_after)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(LocalLoopOptions, enabled, every_n_frames, min_inactive_coverage,
                                   min_inlier_fraction, max_icp_rms_sigma, max_cov_diag,
                                   max_translation_m, max_rotation_deg, grid_step_px, w_rgb,
                                   min_correction_m, graph)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(DenseSlamOptions, map, preprocess, fusion, tracker,
                                   prediction_max_depth, stable_tracking_coverage,
                                   constant_velocity_prior, retry_from_previous_pose,
                                   bootstrap_forward_step_m, bootstrap_forward_steps,
                                   max_frames_extrapolated, skip_repeated_depth,
                                   fuse_at_caller_pose, refine_only_if_lower_cost,
                                   keep_caller_pose_where_degenerate, local_loop)
}  // namespace hsdslam::dense

namespace hsdslam::depth {
NLOHMANN_JSON_SERIALIZE_ENUM(ResizePolicy, {{ResizePolicy::kStretch, "stretch"},
                                            {ResizePolicy::kCenterCrop, "center-crop"},
                                            {ResizePolicy::kBottomCrop, "bottom-crop"}})
NLOHMANN_JSON_SERIALIZE_ENUM(OutputKind, {{OutputKind::kDepth, "depth"},
                                          {OutputKind::kInverseDepth, "inverse-depth"},
                                          {OutputKind::kDisparity, "disparity"}})
NLOHMANN_JSON_SERIALIZE_ENUM(ChannelOrder,
                             {{ChannelOrder::kRGB, "rgb"}, {ChannelOrder::kBGR, "bgr"}})
NLOHMANN_JSON_SERIALIZE_ENUM(ScaleMethod, {{ScaleMethod::kNone, "none"},
                                           {ScaleMethod::kLidar, "lidar"},
                                           {ScaleMethod::kGround, "ground"},
                                           {ScaleMethod::kSparse, "sparse"}})
NLOHMANN_JSON_SERIALIZE_ENUM(LidarFit,
                             {{LidarFit::kLeastSquares, "ls"}, {LidarFit::kRelative, "relative"}})
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(OnnxDepthOptions, model, input_height, input_width,
                                   size_multiple, resize, channels, pixel_scale, mean, stddev,
                                   output, baseline, output_index, min_depth, max_depth, backend,
                                   target, metric)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(StereoOptions, num_disparities, block_size, uniqueness_ratio,
                                   speckle_window, speckle_range, pre_filter_cap, lr_max_diff,
                                   min_disparity_px, max_depth)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(GroundPlaneOptions, band_top, band_bottom, band_left, band_right,
                                   stride, iterations, inlier_ratio, max_normal_angle_deg,
                                   min_inlier_fraction, fixed_normal, seed)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(ScaleRecoveryOptions, method, window, camera_height, max_depth,
                                   lidar_fit, ground)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(DepthSourceOptions, source, network, stereo, depth_dir,
                                   png_scale, relative_sigma, stereo_disparity_sigma_px, scale,
                                   scale_reference)
}  // namespace hsdslam::depth

namespace hsdslam::pipeline {
NLOHMANN_JSON_SERIALIZE_ENUM(HybridMode, {{HybridMode::kO, "O"},
                                          {HybridMode::kH, "H"},
                                          {HybridMode::kHL, "H+L"},
                                          {HybridMode::kDense, "dense"},
                                          {HybridMode::kSparse, "sparse"}})
NLOHMANN_JSON_SERIALIZE_ENUM(SettleOnFinalPoses,
                             {{SettleOnFinalPoses::kNever, "never"},
                              {SettleOnFinalPoses::kWhenMostlySparse, "when-mostly-sparse"},
                              {SettleOnFinalPoses::kAlways, "always"}})
NLOHMANN_JSON_SERIALIZE_ENUM(SettledRefinement, {{SettledRefinement::kDrop, "drop"},
                                                 {SettledRefinement::kKeep, "keep"}})
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(HybridSlamOptions, mode, sparse, dense, deformation,
                                   deform_on_loops, constraint_grid_cols, constraint_grid_rows,
                                   settle_on_final_poses, settled_refinement, loop_error_per_range)
}  // namespace hsdslam::pipeline
namespace hsdslam::pipeline {

void MergeKnownKeys(const nlohmann::json& patch, const std::string& where, nlohmann::json* target) {
  if (!patch.is_object()) throw std::invalid_argument(where + ": expected a JSON object");
  for (const auto& [key, value] : patch.items()) {
    const std::string name = where + "." + key;
    if (!target->contains(key)) throw std::invalid_argument("unknown option " + name);
    nlohmann::json& slot = (*target)[key];
    if (slot.is_object()) {
      MergeKnownKeys(value, name, &slot);
    } else if (value.is_null() || value.is_object()) {
      throw std::invalid_argument(name + ": expected a value like " + slot.dump());
    } else {
      slot = value;
    }
  }
}

namespace {

// nlohmann maps an enum name it does not know to the enum's first value without a word: every
// string must read back as it was given.
void CheckStringsReadBack(const nlohmann::json& given, const nlohmann::json& read,
                          const std::string& where) {
  if (given.is_object()) {
    for (const auto& [key, value] : given.items()) {
      if (read.contains(key)) CheckStringsReadBack(value, read.at(key), where + "." + key);
    }
  } else if (given.is_string() && given != read) {
    throw std::invalid_argument(where + ": unknown value " + given.dump());
  }
}

template <typename T>
void Merge(const nlohmann::json& j, const std::string& where, T* o) {
  nlohmann::json current = *o;
  MergeKnownKeys(j, where, &current);
  try {
    current.get_to(*o);  // listed fields; an unlisted one keeps its value
  } catch (const nlohmann::json::exception& e) {
    throw std::invalid_argument(where + ": " + e.what());
  }
  CheckStringsReadBack(current, nlohmann::json(*o), where);
}

}  // namespace

nlohmann::json ToJson(const sparse::SparseSlamOptions& o) { return o; }
nlohmann::json ToJson(const dense::DenseSlamOptions& o) { return o; }
nlohmann::json ToJson(const HybridSlamOptions& o) { return o; }
nlohmann::json ToJson(const depth::DepthSourceOptions& o) { return o; }

void MergeJson(const nlohmann::json& j, const std::string& where, sparse::SparseSlamOptions* o) {
  Merge(j, where, o);
}
void MergeJson(const nlohmann::json& j, const std::string& where, dense::DenseSlamOptions* o) {
  Merge(j, where, o);
}
void MergeJson(const nlohmann::json& j, const std::string& where, HybridSlamOptions* o) {
  Merge(j, where, o);
}
void MergeJson(const nlohmann::json& j, const std::string& where, depth::DepthSourceOptions* o) {
  Merge(j, where, o);
}

}  // namespace hsdslam::pipeline
// A field added to an options struct changes its size: these fail until the field is listed above
// (an unlisted field would silently keep its default through a configuration). Sizes of GCC 12 on
// x86-64 (Debian 12, the supported platform).
static_assert(sizeof(hsdslam::io::DepthNoiseModel) == 40, "a field was added: list it above");
static_assert(sizeof(hsdslam::sparse::OrbExtractorOptions) == 32,
              "a field was added: list it above");
static_assert(sizeof(hsdslam::sparse::TrackingOptions) == 56, "a field was added: list it above");
static_assert(sizeof(hsdslam::sparse::LocalBAOptions) == 24, "a field was added: list it above");
static_assert(sizeof(hsdslam::sparse::LocalMappingOptions) == 64,
              "a field was added: list it above");
static_assert(sizeof(hsdslam::sparse::LoopClosingOptions) == 96,
              "a field was added: list it above");
static_assert(sizeof(hsdslam::sparse::SparseSlamOptions) == 312,
              "a field was added: list it above");
static_assert(sizeof(hsdslam::dense::SurfelMapOptions) == 12, "a field was added: list it above");
static_assert(sizeof(hsdslam::dense::PreprocessOptions) == 20, "a field was added: list it above");
static_assert(sizeof(hsdslam::dense::FusionOptions) == 80, "a field was added: list it above");
static_assert(sizeof(hsdslam::dense::TrackerOptions) == 168, "a field was added: list it above");
static_assert(sizeof(hsdslam::dense::DenseSlamOptions) == 448, "a field was added: list it above");
static_assert(sizeof(hsdslam::dense::LocalLoopOptions) == 136, "a field was added: list it above");
static_assert(sizeof(hsdslam::dense::DeformationGraphOptions) == 80,
              "a field was added: list it above");
static_assert(sizeof(hsdslam::depth::OnnxDepthOptions) == 232, "a field was added: list it above");
static_assert(sizeof(hsdslam::depth::StereoOptions) == 48, "a field was added: list it above");
static_assert(sizeof(hsdslam::depth::GroundPlaneOptions) == 80, "a field was added: list it above");
static_assert(sizeof(hsdslam::depth::ScaleRecoveryOptions) == 112,
              "a field was added: list it above");
static_assert(sizeof(hsdslam::depth::DepthSourceOptions) == 520,
              "a field was added: list it above");
static_assert(sizeof(hsdslam::pipeline::HybridSlamOptions) == 880,
              "a field was added: list it above");
