#include "synth/synth.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <numbers>
#include <random>
#include <stdexcept>
#include <unordered_set>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <tbb/parallel_pipeline.h>

#include "io/depth_image.h"
#include "io/error.h"
#include "io/lidar.h"
#include "io/ply.h"
#include "io/trajectory.h"
#include "synth/random.h"

namespace hsdslam::synth {

namespace fs = std::filesystem;

namespace {

// KITTI-like rig at the reference size.
constexpr int kRefWidth = 1241, kRefHeight = 376;
constexpr double kRefF = 718.856, kRefCx = 607.1928, kRefCy = 185.2157;

std::string FrameName(size_t i) {
  char buf[16];
  std::snprintf(buf, sizeof(buf), "%06zu", i);
  return buf;
}

void WriteText(const fs::path& file, const std::string& text) {
  std::ofstream f(file);
  if (!f) throw io::IoError(file, "cannot open for writing");
  f << text;
  if (!f) throw io::IoError(file, "write failed");
}

std::string Row(const Eigen::Matrix<double, 3, 4>& M) {
  std::string s;
  char buf[32];
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) {
      std::snprintf(buf, sizeof(buf), "%s%.12e", s.empty() ? "" : " ", M(r, c));
      s += buf;
    }
  }
  return s;
}

void WritePng(const fs::path& file, const cv::Mat& img, int compression) {
  if (!cv::imwrite(file.string(), img, {cv::IMWRITE_PNG_COMPRESSION, compression})) {
    throw io::IoError(file, "cannot write image");
  }
}

uint64_t VoxelKey(const Eigen::Vector3f& p, double voxel) {
  constexpr int64_t kOffset = int64_t{1} << 20;
  auto q = [&](float v) {
    return static_cast<uint64_t>(static_cast<int64_t>(std::floor(v / voxel)) + kOffset) & ((1u << 21) - 1);
  };
  return (q(p.x()) << 42) | (q(p.y()) << 21) | q(p.z());
}

struct SurfaceCandidates {
  std::vector<uint64_t> keys;
  io::PointCloud cloud;
};

const char* const kSubdirs[] = {"image_0", "image_1", "image_2", "image_3", "depth", "predicted_depth",
                                "velodyne"};

}  // namespace

void SynthOptions::Check() const {
  auto fail = [](const std::string& m) { throw std::invalid_argument("SynthOptions: " + m); };
  if (width < 32 || width > 8192 || height < 16 || height > 4096) {
    fail("image size must be within 32x16 .. 8192x4096, got " + std::to_string(width) + "x" +
         std::to_string(height));
  }
  if (!(baseline_m > 0 && baseline_m < 5)) fail("baseline_m must be in (0, 5)");
  if (frames > 1000000) fail("frames must be at most 1000000");
  if (!(surface_voxel_m >= 0.005 && surface_voxel_m <= 5)) fail("surface_voxel_m must be in [0.005, 5]");
  if (!(surface_range_m > 0 && surface_range_m <= 250)) fail("surface_range_m must be in (0, 250]");
  if (surface_every < 1) fail("surface_every must be >= 1");
  if (png_compression < 0 || png_compression > 9) fail("png_compression must be in [0, 9]");
  realism.Check();
  predicted.Check();
  lidar_options.Check();
}

std::string SynthOptions::ToJson() const {
  nlohmann::json j;
  j["generator"] = "hsdslam synth";
  j["preset"] = PresetName(preset);
  j["frames_requested"] = frames;
  j["seed"] = seed;
  j["width"] = width;
  j["height"] = height;
  j["baseline_m"] = baseline_m;
  j["lidar"] = lidar;
  j["shadows"] = shadows;
  j["realism"] = {{"read_noise", realism.read_noise},
                  {"shot_noise", realism.shot_noise},
                  {"exposure_drift", realism.exposure_drift},
                  {"white_balance_drift", realism.white_balance_drift},
                  {"vignetting", realism.vignetting},
                  {"shutter_s", realism.shutter_s},
                  {"lidar_range_noise_m", realism.lidar_range_noise_m}};
  j["predicted_depth"] = {{"scale_error", predicted.scale_error},
                          {"distortion", predicted.distortion},
                          {"edge_blur_px", predicted.edge_blur_px},
                          {"range_error", predicted.range_error},
                          {"max_depth_m", predicted.max_depth_m},
                          {"global_scale", PredictedDepthScale(predicted, seed)}};
  j["lidar_options"] = {{"beams", lidar_options.beams},
                        {"elevation_max_deg", lidar_options.elevation_max_deg},
                        {"elevation_min_deg", lidar_options.elevation_min_deg},
                        {"azimuth_step_deg", lidar_options.azimuth_step_deg},
                        {"max_range_m", lidar_options.max_range_m}};
  j["surface"] = {{"voxel_m", surface_voxel_m}, {"range_m", surface_range_m}, {"every", surface_every}};
  return j.dump(2);
}

SynthScene::SynthScene(const SynthOptions& options)
    : options_(options),
      route_([&] {
        options.Check();
        RouteOptions r;
        r.preset = options.preset;
        r.frames = options.frames;
        r.seed = options.seed;
        return r;
      }()) {
  TownOptions t;
  t.seed = options_.seed;
  t.block_period_m = route_.options().block_period_m;
  town_ = BuildTown(t, route_.MinNode(), route_.MaxNode());
  LightOptions light;
  light.shadows = options_.shadows;
  std::mt19937_64 rng(HashCombine(options_.seed, 0x73756eULL));  // "sun"
  light.sun_elevation_deg = Uniform(rng, 35.0, 55.0);
  light.sun_azimuth_deg = Uniform(rng, 0.0, 360.0);
  renderer_ = std::make_unique<Renderer>(town_, light);
  const double sx = static_cast<double>(options_.width) / kRefWidth;
  const double sy = static_cast<double>(options_.height) / kRefHeight;
  // Scale about pixel corners so that the image keeps its field of view.
  camera_ = geometry::PinholeCamera(options_.width, options_.height, kRefF * sx, kRefF * sy,
                                    (kRefCx + 0.5) * sx - 0.5, (kRefCy + 0.5) * sy - 0.5);
  T_world_map_ = route_.T_map_cam(0.0).Inverse();
}

geometry::SE3 SynthScene::T_world_cam(size_t i) const { return T_world_map_ * T_map_cam(i); }

geometry::SE3 SynthScene::T_left_right() const {
  return geometry::SE3(geometry::SO3(), Eigen::Vector3d(options_.baseline_m, 0, 0));
}

geometry::SE3 SynthScene::T_cam_lidar() {
  Eigen::Matrix3d R;
  R << 0, -1, 0,  //
      0, 0, -1,   //
      1, 0, 0;
  // Like KITTI's roof scanner: 0.08 m above and 0.27 m behind the left camera.
  return geometry::SE3(geometry::SO3(R), Eigen::Vector3d(0.0, -0.08, -0.27));
}

SynthFrame SynthScene::RenderFrame(size_t i, bool with_right, bool with_lidar, bool want_geometry) const {
  SynthFrame f;
  f.index = i;
  f.time = FrameTime(i);
  const geometry::SE3 T_map_left = route_.T_map_cam(f.time);
  f.T_world_cam = T_world_map_ * T_map_left;
  const RealismOptions& re = options_.realism;
  const geometry::SE3 T_map_left_open = route_.T_map_cam(f.time - re.shutter_s);
  ViewOptions vo;
  vo.want_geometry = want_geometry;
  f.left_view = renderer_->Render(camera_, T_map_left, vo);
  f.left_bgr = FormImage(f.left_view.radiance, f.left_view.depth, camera_,
                         T_map_left.Inverse() * T_map_left_open, f.time, re, options_.seed,
                         HashCombine(i, 0));
  cv::cvtColor(f.left_bgr, f.left_gray, cv::COLOR_BGR2GRAY);
  f.depth = f.left_view.depth;
  f.predicted_depth = PredictDepth(f.depth, options_.predicted, options_.seed, i);
  if (with_right) {
    const geometry::SE3 T_map_right = T_map_left * T_left_right();
    const geometry::SE3 T_map_right_open = T_map_left_open * T_left_right();
    ViewOptions rvo;
    const View right = renderer_->Render(camera_, T_map_right, rvo);
    f.right_bgr = FormImage(right.radiance, right.depth, camera_, T_map_right.Inverse() * T_map_right_open,
                            f.time, re, options_.seed, HashCombine(i, 1));
    cv::cvtColor(f.right_bgr, f.right_gray, cv::COLOR_BGR2GRAY);
    f.right_depth = right.depth;
  }
  if (with_lidar) {
    LidarOptions lo = options_.lidar_options;
    lo.range_noise_m = re.lidar_range_noise_m;
    f.lidar = renderer_->CastLidar(T_map_left * T_cam_lidar(), lo, HashCombine(options_.seed, i, 2));
  }
  return f;
}

bool IsSynthOutput(const fs::path& dir) {
  std::error_code ec;
  return fs::is_regular_file(dir / "sequences" / "00" / "synth.json", ec);
}

SynthSummary WriteSynthSequence(const fs::path& out, const SynthOptions& options,
                                const std::function<void(size_t, size_t)>& progress) {
  options.Check();
  const auto start = std::chrono::steady_clock::now();
  std::error_code ec;
  if (fs::exists(out) && !fs::is_directory(out)) throw io::IoError(out, "output exists and is not a folder");
  if (fs::is_directory(out) && !fs::is_empty(out)) {
    if (!IsSynthOutput(out)) {
      throw io::IoError(out, "output folder is not empty and holds no previous synth output "
                             "(sequences/00/synth.json); choose an empty or new folder");
    }
    // A previous synth output is replaced: stale frames of a longer run must not survive.
    for (const char* sub : kSubdirs) fs::remove_all(out / "sequences" / "00" / sub);
    fs::remove(out / "sequences" / "00" / "surface.ply", ec);
    fs::remove(out / "poses" / "00.txt", ec);
  }
  const fs::path seq = out / "sequences" / "00";
  for (const char* sub : kSubdirs) {
    if (!options.lidar && std::string(sub) == "velodyne") continue;
    fs::create_directories(seq / sub);
  }
  fs::create_directories(out / "poses");
  WriteText(seq / "synth.json", options.ToJson() + "\n");

  const SynthScene scene(options);
  const size_t n = scene.NumFrames();
  const geometry::PinholeCamera cam = scene.Camera();
  {
    Eigen::Matrix<double, 3, 4> P0 = Eigen::Matrix<double, 3, 4>::Zero();
    P0.leftCols<3>() = cam.K();
    Eigen::Matrix<double, 3, 4> P1 = P0;
    P1(0, 3) = -cam.fx() * options.baseline_m;
    const Eigen::Matrix<double, 3, 4> Tr = SynthScene::T_cam_lidar().Matrix34();
    WriteText(seq / "calib.txt", "P0: " + Row(P0) + "\nP1: " + Row(P1) + "\nP2: " + Row(P0) + "\nP3: " +
                                     Row(P1) + "\nTr: " + Row(Tr) + "\n");
    std::string times;
    io::Trajectory traj;
    char buf[32];
    for (size_t i = 0; i < n; ++i) {
      std::snprintf(buf, sizeof(buf), "%.6e\n", scene.FrameTime(i));
      times += buf;
      traj.stamps.push_back(scene.FrameTime(i));
      traj.poses.push_back(scene.T_world_cam(i));
    }
    WriteText(seq / "times.txt", times);
    io::WriteKittiTrajectory(out / "poses" / "00.txt", traj);
  }

  io::PointCloud surface;
  std::unordered_set<uint64_t> voxels;
  const Eigen::Matrix3f R_wm = scene.T_world_map().RotationMatrix().cast<float>();
  const Eigen::Vector3f t_wm = scene.T_world_map().Translation().cast<float>();
  size_t next = 0, done = 0;
  tbb::parallel_pipeline(
      3,
      tbb::make_filter<void, size_t>(tbb::filter_mode::serial_in_order,
                                     [&](tbb::flow_control& fc) -> size_t {
                                       if (next >= n) {
                                         fc.stop();
                                         return 0;
                                       }
                                       return next++;
                                     }) &
          tbb::make_filter<size_t, SurfaceCandidates>(
              tbb::filter_mode::parallel,
              [&](size_t i) {
                const bool surf = i % static_cast<size_t>(options.surface_every) == 0;
                const SynthFrame f = scene.RenderFrame(i, true, options.lidar, surf);
                const std::string name = FrameName(i) + ".png";
                WritePng(seq / "image_0" / name, f.left_gray, options.png_compression);
                WritePng(seq / "image_1" / name, f.right_gray, options.png_compression);
                WritePng(seq / "image_2" / name, f.left_bgr, options.png_compression);
                WritePng(seq / "image_3" / name, f.right_bgr, options.png_compression);
                io::WriteDepthPng(seq / "depth" / name, f.depth);
                io::WriteDepthPng(seq / "predicted_depth" / name, f.predicted_depth);
                if (options.lidar) {
                  io::WriteKittiVelodyneBin(seq / "velodyne" / (FrameName(i) + ".bin"), io::LidarScan{f.lidar});
                }
                SurfaceCandidates cand;
                if (!surf) return cand;
                std::unordered_set<uint64_t> local;
                const View& v = f.left_view;
                for (int r = 0; r < v.depth.rows; ++r) {
                  for (int c = 0; c < v.depth.cols; ++c) {
                    const float d = v.depth.at<float>(r, c);
                    if (!(d > 0) || d > options.surface_range_m) continue;
                    const cv::Vec3f pm = v.points.at<cv::Vec3f>(r, c);
                    const Eigen::Vector3f p = R_wm * Eigen::Vector3f(pm[0], pm[1], pm[2]) + t_wm;
                    const uint64_t key = VoxelKey(p, options.surface_voxel_m);
                    if (!local.insert(key).second) continue;
                    const cv::Vec3f nm = v.normals.at<cv::Vec3f>(r, c);
                    const cv::Vec3f rad = v.radiance.at<cv::Vec3f>(r, c);
                    cand.keys.push_back(key);
                    cand.cloud.points.push_back(p);
                    cand.cloud.normals.push_back(R_wm * Eigen::Vector3f(nm[0], nm[1], nm[2]));
                    std::array<uint8_t, 3> rgb;
                    for (int k = 0; k < 3; ++k) {
                      rgb[k] = static_cast<uint8_t>(std::clamp(std::lround(255.0f * rad[k]), 0L, 255L));
                    }
                    cand.cloud.colors.push_back(rgb);
                  }
                }
                return cand;
              }) &
          tbb::make_filter<SurfaceCandidates, void>(tbb::filter_mode::serial_in_order,
                                                    [&](const SurfaceCandidates& cand) {
                                                      for (size_t k = 0; k < cand.keys.size(); ++k) {
                                                        if (!voxels.insert(cand.keys[k]).second) continue;
                                                        surface.points.push_back(cand.cloud.points[k]);
                                                        surface.normals.push_back(cand.cloud.normals[k]);
                                                        surface.colors.push_back(cand.cloud.colors[k]);
                                                      }
                                                      ++done;
                                                      if (progress) progress(done, n);
                                                    }));
  io::WritePly(seq / "surface.ply", surface);
  {
    nlohmann::json j = nlohmann::json::parse(options.ToJson());
    j["frames"] = n;
    j["surface_points"] = surface.size();
    j["complete"] = true;
    WriteText(seq / "synth.json", j.dump(2) + "\n");
  }

  SynthSummary summary;
  summary.frames = n;
  summary.surface_points = surface.size();
  for (size_t i = 1; i < n; ++i) {
    summary.path_length_m += (scene.T_world_cam(i).Translation() - scene.T_world_cam(i - 1).Translation()).norm();
  }
  summary.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return summary;
}

}  // namespace hsdslam::synth
