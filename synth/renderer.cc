#include "synth/renderer.h"

#include <cmath>
#include <limits>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>

#include <embree3/rtcore.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include "synth/random.h"
#include "synth/shading.h"

namespace hsdslam::synth {

namespace {

using Vec3f = Eigen::Vector3f;

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
constexpr float kHazeDistance = 150.0f;  // metres
const Vec3f kHorizon(0.80f, 0.85f, 0.90f);

double Rad(double deg) { return deg * std::numbers::pi / 180.0; }

struct Hit {
  bool valid = false;
  float t = 0;
  uint32_t geom = 0;
  Vec3f n;  // unit, facing the ray origin
};

Hit Cast(RTCScene scene, const Vec3f& org, const Vec3f& dir, float tnear, float tfar) {
  RTCIntersectContext ctx;
  rtcInitIntersectContext(&ctx);
  RTCRayHit rh;
  rh.ray.org_x = org.x();
  rh.ray.org_y = org.y();
  rh.ray.org_z = org.z();
  rh.ray.dir_x = dir.x();
  rh.ray.dir_y = dir.y();
  rh.ray.dir_z = dir.z();
  rh.ray.tnear = tnear;
  rh.ray.tfar = tfar;
  rh.ray.time = 0;
  rh.ray.mask = 0xFFFFFFFFu;
  rh.ray.id = 0;
  rh.ray.flags = 0;
  rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
  rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  rtcIntersect1(scene, &ctx, &rh);
  Hit h;
  if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return h;
  h.valid = true;
  h.t = rh.ray.tfar;
  h.geom = rh.hit.geomID;
  h.n = Vec3f(rh.hit.Ng_x, rh.hit.Ng_y, rh.hit.Ng_z).normalized();
  if (h.n.dot(dir) > 0) h.n = -h.n;
  return h;
}

}  // namespace

void LightOptions::Check() const {
  if (!(sun_elevation_deg > 0 && sun_elevation_deg <= 90)) {
    throw std::invalid_argument("LightOptions: sun_elevation_deg must be in (0, 90]");
  }
  if (!std::isfinite(sun_azimuth_deg)) throw std::invalid_argument("LightOptions: sun_azimuth_deg must be finite");
  if (!(sun_intensity >= 0 && ambient >= 0 && sun_intensity + ambient > 0 && sun_intensity + ambient < 4)) {
    throw std::invalid_argument("LightOptions: sun_intensity and ambient must be >= 0 with a sum in (0, 4)");
  }
}

void LidarOptions::Check() const {
  auto fail = [](const std::string& m) { throw std::invalid_argument("LidarOptions: " + m); };
  if (beams < 1 || beams > 512) fail("beams must be in [1, 512]");
  if (!(elevation_max_deg > elevation_min_deg && elevation_max_deg <= 90 && elevation_min_deg >= -90)) {
    fail("elevations must satisfy -90 <= min < max <= 90");
  }
  if (!(azimuth_step_deg >= 0.01 && azimuth_step_deg <= 10)) fail("azimuth_step_deg must be in [0.01, 10]");
  if (!(max_range_m > min_range_m && min_range_m >= 0)) fail("ranges must satisfy 0 <= min < max");
  if (!(range_noise_m >= 0 && range_noise_m < 1)) fail("range_noise_m must be in [0, 1)");
}

void Renderer::DeviceDeleter::operator()(RTCDeviceTy* d) const { rtcReleaseDevice(d); }
void Renderer::SceneDeleter::operator()(RTCSceneTy* s) const { rtcReleaseScene(s); }

Renderer::Renderer(const Town& town, const LightOptions& light, const char* embree_config)
    : town_(town), light_(light) {
  light_.Check();
  const double el = Rad(light_.sun_elevation_deg), az = Rad(light_.sun_azimuth_deg);
  sun_dir_ = Vec3f(static_cast<float>(std::cos(el) * std::cos(az)),
                   static_cast<float>(std::cos(el) * std::sin(az)), static_cast<float>(std::sin(el)));
  device_.reset(rtcNewDevice(embree_config));
  if (!device_) throw std::runtime_error("Embree: cannot create a device");
  scene_.reset(rtcNewScene(device_.get()));
  for (const Mesh& mesh : town_.meshes) {
    if (mesh.triangles.empty()) continue;
    RTCGeometry geom = rtcNewGeometry(device_.get(), RTC_GEOMETRY_TYPE_TRIANGLE);
    auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3,
                                                          3 * sizeof(float), mesh.vertices.size()));
    for (size_t k = 0; k < mesh.vertices.size(); ++k) {
      v[3 * k] = mesh.vertices[k].x();
      v[3 * k + 1] = mesh.vertices[k].y();
      v[3 * k + 2] = mesh.vertices[k].z();
    }
    auto* idx = static_cast<uint32_t*>(rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3,
                                                               3 * sizeof(uint32_t), mesh.triangles.size()));
    for (size_t k = 0; k < mesh.triangles.size(); ++k) {
      for (int c = 0; c < 3; ++c) idx[3 * k + c] = mesh.triangles[k][c];
    }
    rtcCommitGeometry(geom);
    const uint32_t id = rtcAttachGeometry(scene_.get(), geom);
    rtcReleaseGeometry(geom);
    if (material_of_geometry_.size() <= id) material_of_geometry_.resize(id + 1, 0);
    material_of_geometry_[id] = mesh.material;
  }
  rtcSetSceneBuildQuality(scene_.get(), RTC_BUILD_QUALITY_HIGH);
  rtcCommitScene(scene_.get());
  if (rtcGetDeviceError(device_.get()) != RTC_ERROR_NONE) {
    throw std::runtime_error("Embree: building the scene failed");
  }
}

Renderer::~Renderer() = default;

View Renderer::Render(const geometry::PinholeCamera& camera, const geometry::SE3& T_map_cam,
                      const ViewOptions& options) const {
  const int W = camera.width(), H = camera.height();
  if (W <= 0 || H <= 0) throw std::invalid_argument("Renderer: camera has an empty image");
  View view;
  view.radiance.create(H, W, CV_32FC3);
  view.depth.create(H, W, CV_32FC1);
  if (options.want_geometry) {
    view.points.create(H, W, CV_32FC3);
    view.normals.create(H, W, CV_32FC3);
    view.albedo.create(H, W, CV_32FC3);
  }
  const Eigen::Matrix3f R = T_map_cam.RotationMatrix().cast<float>();
  const Vec3f org = T_map_cam.Translation().cast<float>();
  const float fx = static_cast<float>(camera.fx()), fy = static_cast<float>(camera.fy());
  const float cx = static_cast<float>(camera.cx()), cy = static_cast<float>(camera.cy());
  const float inv_f = 2.0f / (fx + fy);
  const auto tfar = static_cast<float>(options.max_range_m);
  const auto sun = static_cast<float>(light_.sun_intensity), amb = static_cast<float>(light_.ambient);
  RTCScene scene = scene_.get();
  constexpr int kLanes = 8;  // packets of 8 horizontally adjacent, coherent rays
  tbb::parallel_for(tbb::blocked_range<int>(0, H, 4), [&](const tbb::blocked_range<int>& rows) {
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    for (int r = rows.begin(); r < rows.end(); ++r) {
      auto* rad = view.radiance.ptr<cv::Vec3f>(r);
      auto* dep = view.depth.ptr<float>(r);
      for (int c0 = 0; c0 < W; c0 += kLanes) {
        alignas(32) int valid[kLanes];
        RTCRayHit8 rh;
        float len[kLanes];
        Vec3f dirs[kLanes];
        for (int k = 0; k < kLanes; ++k) {
          const int c = std::min(c0 + k, W - 1);
          valid[k] = c0 + k < W ? -1 : 0;
          const Vec3f ray_cam((static_cast<float>(c) - cx) / fx, (static_cast<float>(r) - cy) / fy, 1.0f);
          len[k] = ray_cam.norm();
          dirs[k] = R * (ray_cam / len[k]);
          rh.ray.org_x[k] = org.x();
          rh.ray.org_y[k] = org.y();
          rh.ray.org_z[k] = org.z();
          rh.ray.dir_x[k] = dirs[k].x();
          rh.ray.dir_y[k] = dirs[k].y();
          rh.ray.dir_z[k] = dirs[k].z();
          rh.ray.tnear[k] = 0.05f;
          rh.ray.tfar[k] = tfar * len[k];
          rh.ray.time[k] = 0;
          rh.ray.mask[k] = 0xFFFFFFFFu;
          rh.ray.id[k] = 0;
          rh.ray.flags[k] = 0;
          rh.hit.geomID[k] = RTC_INVALID_GEOMETRY_ID;
          rh.hit.instID[0][k] = RTC_INVALID_GEOMETRY_ID;
        }
        rtcIntersect8(valid, scene, &ctx, &rh);
        // Shade, and collect the shadow rays of the lit lanes into one packet.
        alignas(32) int shadow_valid[kLanes];
        RTCRay8 shadow;
        Vec3f albedo[kLanes], normal[kLanes], point[kLanes];
        float ndl[kLanes];
        for (int k = 0; k < kLanes; ++k) {
          shadow_valid[k] = 0;
          ndl[k] = 0;
          if (!valid[k] || rh.hit.geomID[k] == RTC_INVALID_GEOMETRY_ID) continue;
          const float t = rh.ray.tfar[k];
          Vec3f n = Vec3f(rh.hit.Ng_x[k], rh.hit.Ng_y[k], rh.hit.Ng_z[k]).normalized();
          if (n.dot(dirs[k]) > 0) n = -n;
          SurfaceHit sh;
          sh.p = org + dirs[k] * t;
          sh.n = n;
          sh.dir = dirs[k];
          sh.pixel_size = t * inv_f;
          const Material& mat = town_.materials[material_of_geometry_[rh.hit.geomID[k]]];
          albedo[k] = Albedo(mat, town_.options, sh);
          normal[k] = n;
          point[k] = sh.p;
          ndl[k] = n.dot(sun_dir_);
          if (ndl[k] > 0 && light_.shadows) {
            shadow_valid[k] = -1;
            const Vec3f o = sh.p + n * 1e-3f;
            shadow.org_x[k] = o.x();
            shadow.org_y[k] = o.y();
            shadow.org_z[k] = o.z();
            shadow.dir_x[k] = sun_dir_.x();
            shadow.dir_y[k] = sun_dir_.y();
            shadow.dir_z[k] = sun_dir_.z();
            shadow.tnear[k] = 0.0f;
            shadow.tfar[k] = 1e4f;
            shadow.time[k] = 0;
            shadow.mask[k] = 0xFFFFFFFFu;
            shadow.id[k] = 0;
            shadow.flags[k] = 0;
          }
        }
        if (light_.shadows) rtcOccluded8(shadow_valid, scene, &ctx, &shadow);
        for (int k = 0; k < kLanes && c0 + k < W; ++k) {
          const int c = c0 + k;
          if (rh.hit.geomID[k] == RTC_INVALID_GEOMETRY_ID) {
            const Vec3f sky = SkyColor(dirs[k]);
            rad[c] = cv::Vec3f(sky.x(), sky.y(), sky.z());
            dep[c] = 0.0f;
            if (options.want_geometry) {
              view.points.ptr<cv::Vec3f>(r)[c] = cv::Vec3f(kNaN, kNaN, kNaN);
              view.normals.ptr<cv::Vec3f>(r)[c] = cv::Vec3f(kNaN, kNaN, kNaN);
              view.albedo.ptr<cv::Vec3f>(r)[c] = cv::Vec3f(sky.x(), sky.y(), sky.z());
            }
            continue;
          }
          float light = amb * (0.8f + 0.2f * normal[k].z());
          // Embree marks an occluded shadow ray with tfar = -inf.
          const bool lit = ndl[k] > 0 && (!light_.shadows || shadow.tfar[k] >= 0);
          if (lit) light += sun * ndl[k];
          // Aerial perspective: distant surfaces fade towards the horizon colour.
          const float haze = 1.0f - std::exp(-rh.ray.tfar[k] / kHazeDistance);
          const Vec3f out = albedo[k] * light * (1.0f - haze) + kHorizon * haze;
          rad[c] = cv::Vec3f(out.x(), out.y(), out.z());
          dep[c] = rh.ray.tfar[k] / len[k];
          if (options.want_geometry) {
            view.points.ptr<cv::Vec3f>(r)[c] = cv::Vec3f(point[k].x(), point[k].y(), point[k].z());
            view.normals.ptr<cv::Vec3f>(r)[c] = cv::Vec3f(normal[k].x(), normal[k].y(), normal[k].z());
            view.albedo.ptr<cv::Vec3f>(r)[c] = cv::Vec3f(albedo[k].x(), albedo[k].y(), albedo[k].z());
          }
        }
      }
    }
  });
  return view;
}

std::vector<Eigen::Vector4f> Renderer::CastLidar(const geometry::SE3& T_map_lidar, const LidarOptions& options,
                                                 uint64_t noise_seed) const {
  options.Check();
  const int steps = static_cast<int>(std::lround(360.0 / options.azimuth_step_deg));
  const Eigen::Matrix3f R = T_map_lidar.RotationMatrix().cast<float>();
  const Vec3f org = T_map_lidar.Translation().cast<float>();
  std::vector<std::vector<Eigen::Vector4f>> per_beam(options.beams);
  RTCScene scene = scene_.get();
  tbb::parallel_for(0, options.beams, [&](int b) {
    const double el = Rad(options.beams == 1 ? options.elevation_max_deg
                                             : options.elevation_max_deg -
                                                   (options.elevation_max_deg - options.elevation_min_deg) *
                                                       b / (options.beams - 1));
    std::mt19937_64 rng(HashCombine(noise_seed, static_cast<uint64_t>(b)));
    auto& out = per_beam[b];
    out.reserve(steps);
    for (int k = 0; k < steps; ++k) {
      const double az = Rad(options.azimuth_step_deg * k);
      const Vec3f d_l(static_cast<float>(std::cos(el) * std::cos(az)),
                      static_cast<float>(std::cos(el) * std::sin(az)), static_cast<float>(std::sin(el)));
      const double noise = options.range_noise_m > 0 ? options.range_noise_m * Normal(rng) : 0.0;
      const Hit hit = Cast(scene, org, R * d_l, static_cast<float>(options.min_range_m),
                           static_cast<float>(options.max_range_m));
      if (!hit.valid) continue;
      SurfaceHit sh;
      sh.dir = R * d_l;
      sh.p = org + sh.dir * hit.t;
      sh.n = hit.n;
      sh.pixel_size = hit.t * static_cast<float>(Rad(options.azimuth_step_deg));
      const Material& mat = town_.materials[material_of_geometry_[hit.geom]];
      const Vec3f albedo = Albedo(mat, town_.options, sh);
      const float range = hit.t + static_cast<float>(noise);
      const Vec3f p = d_l * range;
      const float refl = std::clamp(0.3f * albedo.x() + 0.59f * albedo.y() + 0.11f * albedo.z(), 0.0f, 1.0f);
      out.emplace_back(p.x(), p.y(), p.z(), refl);
    }
  });
  std::vector<Eigen::Vector4f> points;
  for (const auto& beam : per_beam) points.insert(points.end(), beam.begin(), beam.end());
  return points;
}

}  // namespace hsdslam::synth
