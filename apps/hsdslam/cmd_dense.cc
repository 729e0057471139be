// hsdslam dense: dense-only RGB-D SLAM (ElasticFusion mode without loop closure): frame-to-model
// tracking from a constant-velocity prediction of the pose and surfel fusion, writing the
// trajectory, the map, timings and PNG renders.
#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/json_file.h"
#include "apps/hsdslam/depth_cli.h"
#include "apps/hsdslam/progress.h"
#include "dense/dense_slam.h"
#include "dense/render.h"
#include "dense/surfel_export.h"
#include "io/error.h"
#include "io/ply.h"
#include "io/sequence.h"
#include "io/trajectory.h"

namespace hsdslam::app {
namespace {

namespace fs = std::filesystem;

struct DenseArgs {
  std::string sequence;
  std::string out;
  DepthCliOptions depth;
  size_t frames = 0;  // 0 = all
  // The library's defaults (the reasons are in dense/frame_to_model_tracker.h, dense_slam.h).
  float max_depth = dense::DenseSlamOptions{}.prediction_max_depth;
  float w_rgb = 0.0f;  // ICP only: see TrackerOptions::w_rgb
  float icp_dist = dense::TrackerOptions{}.icp_max_dist_m;
  float icp_dist_rel = dense::TrackerOptions{}.icp_max_dist_rel;
  float icp_huber = dense::TrackerOptions{}.icp_huber_sigma;
  bool no_velocity_prior = !dense::DenseSlamOptions{}.constant_velocity_prior;
  int bootstrap_steps = dense::DenseSlamOptions{}.bootstrap_forward_steps;
  bool no_render = false;
  bool keep_repeated = !dense::DenseSlamOptions{}.skip_repeated_depth;
  float stable_coverage = dense::DenseSlamOptions{}.stable_tracking_coverage;
  bool prealign = false;
  bool filtered_vertices = false;
};

double Median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  return *mid;
}

int RunDense(const DenseArgs& args) {
  const auto seq = io::OpenSequence(args.sequence);
  auto source = MakeDepthSourceFromCli(args.depth, *seq);
  const size_t n = args.frames > 0 ? std::min(args.frames, seq->NumFrames()) : seq->NumFrames();
  if (n == 0) throw io::IoError(args.sequence, "the sequence has no frames");
  const fs::path out(args.out);
  fs::create_directories(out);

  dense::DenseSlamOptions options;
  options.preprocess.max_depth = args.max_depth;
  options.prediction_max_depth = args.max_depth;
  options.tracker.w_rgb = args.w_rgb;
  options.tracker.icp_max_dist_m = args.icp_dist;
  options.tracker.icp_max_dist_rel = args.icp_dist_rel;
  dense::ApplyDepthNoise(source->Noise(*seq), &options);
  options.tracker.icp_huber_sigma = args.icp_huber;
  options.constant_velocity_prior = !args.no_velocity_prior;
  options.bootstrap_forward_steps = args.bootstrap_steps;
  options.skip_repeated_depth = !args.keep_repeated;
  options.stable_tracking_coverage = args.stable_coverage;
  options.tracker.rotation_prealign = args.prealign;
  options.tracker.filtered_live_vertices = args.filtered_vertices;
  options.Check();
  dense::DenseSlam slam(seq->Camera(), options);

  std::ofstream csv(out / "timing.csv");
  if (!csv) throw io::IoError(out / "timing.csv", "cannot write");
  csv << "frame,name,tracked,fused,load_ms,depth_ms,preprocess_ms,tracking_ms,prediction_ms,"
         "fusion_ms,total_ms,surfels,surfels_in_view,icp_inliers,icp_rms_m,rgb_inliers,"
         "max_cov_diag,init,failure\n";
  io::Trajectory traj;
  std::vector<double> t_track, t_fuse, t_pred, t_total;
  size_t tracked = 0;
  std::map<std::string, size_t> inits;
  size_t repeated = 0;
  ProgressBar bar("dense", n);
  for (size_t i = 0; i < n; ++i) {
    auto t0 = std::chrono::steady_clock::now();
    const io::Frame frame = seq->LoadFrame(i);
    const double load_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    t0 = std::chrono::steady_clock::now();
    const depth::DepthMap dm = source->ComputeFrame(*seq, frame);
    const double depth_ms =
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    const cv::Mat& image = frame.color.empty() ? frame.gray : frame.color;
    const dense::DenseFrameResult r = slam.Process(image, dm.depth);
    tracked += r.tracked;
    if (r.tracked && !r.init.empty()) ++inits[r.init];
    repeated += r.repeated_depth;
    traj.stamps.push_back(frame.timestamp);
    traj.poses.push_back(r.T_world_cam);
    const double total = r.ms_preprocess + r.ms_tracking + r.ms_prediction + r.ms_fusion;
    t_track.push_back(r.ms_tracking);
    t_fuse.push_back(r.ms_fusion);
    t_pred.push_back(r.ms_prediction);
    t_total.push_back(total);
    std::string why = r.failure;
    std::replace(why.begin(), why.end(), ',', ';');
    csv << i << ',' << frame.name << ',' << r.tracked << ',' << r.fused << ',' << load_ms << ','
        << depth_ms << ',' << r.ms_preprocess << ',' << r.ms_tracking << ',' << r.ms_prediction
        << ',' << r.ms_fusion << ',' << total << ',' << r.surfels << ',' << r.surfels_in_view << ','
        << r.tracking.icp_inliers << ',' << r.tracking.icp_rms << ',' << r.tracking.rgb_inliers
        << ',' << r.tracking.max_cov_diag << ',' << r.init << ',' << why << '\n';
    if (!r.tracked) spdlog::debug("frame {}: tracking failed: {}", i, r.failure);
    bar.Update(i + 1);
  }
  io::WriteTumTrajectory(out / "trajectory.tum", traj);
  io::WriteKittiTrajectory(out / "trajectory.kitti", traj);
  const io::PointCloud cloud = dense::StableSurfelCloud(slam.map());
  io::WritePly(out / "map.ply", cloud);
  if (!args.no_render && !traj.poses.empty()) {
    // Stable surfels of any age, from the last pose, and from above (up = the first camera's -y).
    dense::WritePng(out / "render_final.png",
                    dense::RenderView(slam.map(), slam.camera(), traj.poses.back(), {}));
    const Eigen::Vector3d up = traj.poses.front().RotationMatrix() * Eigen::Vector3d(0, -1, 0);
    const dense::BirdseyeView top = dense::RenderBirdseye(slam.map(), up, {});
    if (top.image.empty()) {
      spdlog::warn("dense: no stable surfels, no bird's-eye render");
    } else {
      dense::WritePng(out / "render_birdseye.png", top.image);
    }
  }

  nlohmann::json summary;
  summary["sequence"] = args.sequence;
  summary["depth_source"] = source->Name();
  summary["frames"] = n;
  summary["tracked"] = tracked;
  summary["failed"] = n - tracked - repeated;  // repeated depth frames are not failures
  summary["surfels"] = slam.map().size();
  summary["stable_surfels"] = cloud.size();
  summary["tracked_from"] = inits;
  summary["repeated_depth_frames"] = repeated;  // not tracked: pose predicted, not fused
  summary["median_ms"] = {{"tracking", Median(t_track)},
                          {"prediction", Median(t_pred)},
                          {"fusion", Median(t_fuse)},
                          {"total", Median(t_total)}};
  const double med = Median(t_total);
  summary["median_fps"] = med > 0 ? 1000.0 / med : 0.0;
  WriteJsonFile(out / "summary.json", summary);
  spdlog::info("dense: {} frames, {} tracked, {} surfels ({} stable), median {:.1f} ms/frame -> {}",
               n, tracked, slam.map().size(), cloud.size(), med, out.string());
  return 0;
}

}  // namespace

void AddDenseCommand(CLI::App& app) {
  auto args = std::make_shared<DenseArgs>();
  args->depth.source = "sensor";
  auto* sub = app.add_subcommand(
      "dense", "Dense-only RGB-D SLAM: surfel fusion with frame-to-model tracking (no loop closure)");
  sub->add_option("SEQUENCE", args->sequence, "Sequence folder (7-Scenes, TUM RGB-D, KITTI, ...)")
      ->required();
  sub->add_option("--out", args->out, "Output folder")->required();
  AddDepthOptions(*sub, args->depth);
  sub->add_option("--frames", args->frames, "Process only the first N frames (0 = all)");
  sub->add_option("--depth-cutoff", args->max_depth,
                  "Fuse and track only depth up to this (metres; EF indoor default 3)")
      ->capture_default_str();
  sub->add_option("--w-rgb", args->w_rgb,
                  "Weight of the photometric term in the joint cost (the paper's 0.1; off by "
                  "default, see docs/BENCHMARKS.md)")
      ->capture_default_str();
  sub->add_option("--icp-dist", args->icp_dist, "ICP association distance gate (metres)")
      ->capture_default_str();
  sub->add_option("--icp-dist-rel", args->icp_dist_rel,
                  "ICP gate relative to depth: the gate is max(--icp-dist, this x depth); "
                  "outdoor depth reaches 80 m")
      ->capture_default_str();
  sub->add_option("--icp-huber", args->icp_huber,
                  "Huber threshold of the ICP residuals in standard deviations of the depth "
                  "source's noise (0 = least squares)")
      ->capture_default_str();
  sub->add_flag("--no-velocity-prior", args->no_velocity_prior,
                "Track from the previous pose (ElasticFusion) instead of the constant-velocity "
                "prediction; fails at driving speed");
  sub->add_option("--bootstrap-steps", args->bootstrap_steps,
                  "While no motion is known, forward/backward hypotheses of 0.5 m steps tried "
                  "when tracking from the previous pose fails (0 = off)")
      ->capture_default_str();
  sub->add_flag("--no-render", args->no_render, "Do not write the PNG renders");
  sub->add_flag("--keep-repeated-depth", args->keep_repeated,
                "Track and fuse a depth image identical to the previous one (by default such a "
                "repeated sensor frame gets the predicted pose and is skipped)");
  sub->add_option("--stable-coverage", args->stable_coverage,
                  "Track against stable surfels only while they cover this fraction of the image "
                  "(0 = always all active surfels)")
      ->capture_default_str();
  sub->add_flag("--prealign", args->prealign, "Rotation-only photometric pre-alignment");
  sub->add_flag("--filtered-vertices", args->filtered_vertices,
                "Track with points from the bilateral-filtered depth (EF) instead of the raw depth");
  sub->footer(
      "Writes OUT/trajectory.tum, OUT/trajectory.kitti, OUT/map.ply (stable surfels), "
      "OUT/timing.csv, OUT/summary.json, and renders of the stable surfels from the last pose "
      "(OUT/render_final.png) and from above (OUT/render_birdseye.png).\n\nExample:\n"
      "  hsdslam dense ../shared/data/7scenes --depth sensor --out runs/7scenes-dense");
  sub->callback([args] { RunCommand([args] { return RunDense(*args); }); });
}

}  // namespace hsdslam::app
