#include "synth/synth.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <opencv2/features2d.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>
#include <vector>

#include "io/depth_image.h"
#include "io/error.h"
#include "io/kitti_odometry.h"
#include "io/lidar.h"
#include "io/ply.h"
#include "io/sequence.h"
#include "io/trajectory.h"
#include "synth/renderer.h"
#include "tests/testing.h"

namespace hsdslam::synth {
namespace {

namespace fs = std::filesystem;

double Median(std::vector<double> v) {
  if (v.empty()) return std::nan("");
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

float BilinearGray(const cv::Mat& img, double x, double y) {
  const int x0 = static_cast<int>(std::floor(x)), y0 = static_cast<int>(std::floor(y));
  const double ax = x - x0, ay = y - y0;
  auto at = [&](int yy, int xx) { return static_cast<double>(img.at<uint8_t>(yy, xx)); };
  return static_cast<float>((at(y0, x0) * (1 - ax) + at(y0, x0 + 1) * ax) * (1 - ay) +
                            (at(y0 + 1, x0) * (1 - ax) + at(y0 + 1, x0 + 1) * ax) * ay);
}

SynthOptions SmallClean(Preset preset, int w, int h) {
  SynthOptions o;
  o.preset = preset;
  o.width = w;
  o.height = h;
  o.realism = RealismOptions::Clean();
  return o;
}

std::string ReadAll(const fs::path& f) {
  std::ifstream in(f, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// Warps `src` into the view of `dst` using dst's depth and the relative pose; returns the absolute
// grey differences on pixels whose point is visible (depth-consistent) in `src` too.
std::vector<double> WarpErrors(const cv::Mat& dst_gray, const cv::Mat& dst_depth, const cv::Mat& src_gray,
                               const cv::Mat& src_depth, const geometry::PinholeCamera& cam,
                               const geometry::SE3& T_src_dst) {
  std::vector<double> err;
  for (int r = 2; r < dst_gray.rows - 2; ++r) {
    for (int c = 2; c < dst_gray.cols - 2; ++c) {
      const float d = dst_depth.at<float>(r, c);
      if (!(d > 0) || d > 60) continue;
      const Eigen::Vector3d p = T_src_dst * cam.Unproject({c, r}, d);
      const auto uv = cam.Project(p);
      if (!uv || !cam.InImage(*uv, 2.0)) continue;
      const int ur = static_cast<int>(std::lround(uv->x())), vr = static_cast<int>(std::lround(uv->y()));
      const float ds = src_depth.at<float>(vr, ur);
      if (!(ds > 0) || std::abs(ds - p.z()) > 0.01 * p.z()) continue;  // occluded or off an edge
      err.push_back(std::abs(BilinearGray(src_gray, uv->x(), uv->y()) - dst_gray.at<uint8_t>(r, c)));
    }
  }
  return err;
}

TEST(SynthTest, WarpingFrameIIntoIPlusOneReproducesIt) {
  const SynthScene scene(SmallClean(Preset::kShort, 620, 188));
  for (size_t i : {size_t{5}, size_t{60}}) {
    const SynthFrame a = scene.RenderFrame(i, false, false), b = scene.RenderFrame(i + 1, false, false);
    const geometry::SE3 T_a_b = a.T_world_cam.Inverse() * b.T_world_cam;
    const auto err = WarpErrors(b.left_gray, b.depth, a.left_gray, a.depth, scene.Camera(), T_a_b);
    ASSERT_GT(err.size(), 620u * 188u / 4) << "too few static unoccluded pixels";
    RecordProperty("median_abs_error_frame_" + std::to_string(i), std::to_string(Median(err)));
    EXPECT_LT(Median(err), 3.0) << "frame " << i;
  }
}

TEST(SynthTest, RightImageIsTheLeftWarpedByDepthAndBaseline) {
  const SynthScene scene(SmallClean(Preset::kShort, 620, 188));
  const SynthFrame f = scene.RenderFrame(30, true, false);
  const geometry::SE3 T_left_right = scene.T_left_right();
  // Pixels of the right image, fetched from the left one through the right depth.
  const auto err = WarpErrors(f.right_gray, f.right_depth, f.left_gray, f.depth, scene.Camera(), T_left_right);
  ASSERT_GT(err.size(), 620u * 188u / 4);
  RecordProperty("median_abs_error", std::to_string(Median(err)));
  EXPECT_LT(Median(err), 3.0);
  // The disparity of a pixel is fx * b / z: check it on the depth maps themselves.
  std::vector<double> rel;
  for (int r = 0; r < f.depth.rows; r += 3) {
    for (int c = 0; c < f.depth.cols; c += 3) {
      const float z = f.depth.at<float>(r, c);
      if (!(z > 2)) continue;
      const double ur = c - scene.Camera().fx() * 0.54 / z;
      if (ur < 0) continue;
      const float zr = f.right_depth.at<float>(r, static_cast<int>(std::lround(ur)));
      if (zr > 0) rel.push_back(std::abs(zr - z) / z);
    }
  }
  EXPECT_LT(Median(rel), 0.01);
}

TEST(SynthTest, LidarMatchesTheDepthMaps) {
  const SynthScene scene(SmallClean(Preset::kShort, 620, 188));
  for (size_t i : {size_t{0}, size_t{50}}) {
    const SynthFrame f = scene.RenderFrame(i, false, true);
    ASSERT_GT(f.lidar.size(), 50000u);  // 64 x 1800 rays, most hit something
    const cv::Mat sparse = io::ProjectLidarToDepth(io::LidarScan{f.lidar}, SynthScene::T_cam_lidar(), scene.Camera());
    std::vector<double> rel;
    for (int r = 0; r < sparse.rows; ++r) {
      for (int c = 0; c < sparse.cols; ++c) {
        const float zl = sparse.at<float>(r, c), zd = f.depth.at<float>(r, c);
        if (zl > 0 && zd > 0) rel.push_back(std::abs(zl - zd) / zd);
      }
    }
    ASSERT_GT(rel.size(), 3000u);
    RecordProperty("median_rel_diff_frame_" + std::to_string(i), std::to_string(Median(rel)));
    EXPECT_LT(Median(rel), 0.01) << "frame " << i;
  }
}

TEST(SynthTest, OrbFindsWellSpreadFeaturesAtFullSize) {
  SynthOptions o;  // default realism: typical frames
  o.preset = Preset::kLoop;
  const SynthScene scene(o);
  auto orb = cv::ORB::create(2000);
  for (size_t i : {size_t{0}, size_t{200}, size_t{450}}) {
    const SynthFrame f = scene.RenderFrame(i, false, false);
    std::vector<cv::KeyPoint> kps;
    orb->detect(f.left_gray, kps);
    int cells[4][8] = {};
    for (const auto& k : kps) {
      const int cx = std::min(7, static_cast<int>(k.pt.x * 8 / f.left_gray.cols));
      const int cy = std::min(3, static_cast<int>(k.pt.y * 4 / f.left_gray.rows));
      ++cells[cy][cx];
    }
    int covered = 0;
    for (const auto& row : cells) covered += static_cast<int>(std::count_if(std::begin(row), std::end(row), [](int n) { return n >= 2; }));
    RecordProperty("orb_frame_" + std::to_string(i), std::to_string(kps.size()) + " keypoints, " +
                                                     std::to_string(covered) + "/32 cells");
    EXPECT_GE(kps.size(), 1000u) << "frame " << i;
    EXPECT_GE(covered, 20) << "frame " << i << ": " << covered << " of 32 cells";  // >= 60 %
  }
}

TEST(SynthTest, PredictedDepthIsNetworkLike) {
  SynthOptions o = SmallClean(Preset::kShort, 620, 188);
  const SynthScene scene(o);
  const SynthFrame f = scene.RenderFrame(10, false, false);
  const double scale = PredictedDepthScale(o.predicted, o.seed);
  std::vector<double> ratio;
  int sky_with_depth = 0;
  for (int r = 0; r < f.depth.rows; ++r) {
    for (int c = 0; c < f.depth.cols; ++c) {
      const float d = f.depth.at<float>(r, c), p = f.predicted_depth.at<float>(r, c);
      if (d <= 0) {
        sky_with_depth += p > 0;
        continue;
      }
      if (d < 60) ratio.push_back(p / d);
    }
  }
  EXPECT_EQ(sky_with_depth, 0);
  ASSERT_FALSE(ratio.empty());
  RecordProperty("median_ratio", std::to_string(Median(ratio)));
  RecordProperty("global_scale", std::to_string(scale));
  EXPECT_NEAR(Median(ratio), scale, 0.05);
  EXPECT_NE(scale, 1.0);
  std::vector<double> dev;
  for (double q : ratio) dev.push_back(std::abs(q / scale - 1));
  EXPECT_GT(Median(dev), 0.005);  // really corrupted
  EXPECT_LT(Median(dev), 0.15);   // but still useful
}

bool SameBytes(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() && a.isContinuous() && b.isContinuous() &&
         std::equal(a.datastart, a.dataend, b.datastart);
}

// The default device renders the bytes of Embree's AVX2 kernels, whatever the CPU offers beyond
// AVX2: on an AVX-512 CPU Embree's own choice gave other depth and images, so the default render
// and every figure measured on it depended on the machine.
TEST(SynthTest, RendersTheSameBytesOnEveryCpuWithAvx2) {
  if (!__builtin_cpu_supports("avx2")) GTEST_SKIP() << "this CPU has no AVX2";
  const SynthScene scene(SmallClean(Preset::kLoop, 320, 96));
  const Renderer capped(scene.town(), LightOptions{});
  const Renderer avx2(scene.town(), LightOptions{}, "isa=avx2");
  const Renderer best(scene.town(), LightOptions{}, nullptr);
  ViewOptions vo;
  vo.want_geometry = true;
  int differs_at_best = 0;
  for (size_t i : {0, 40, 80}) {
    const View a = capped.Render(scene.Camera(), scene.T_map_cam(i), vo);
    const View b = avx2.Render(scene.Camera(), scene.T_map_cam(i), vo);
    EXPECT_TRUE(SameBytes(a.depth, b.depth)) << i;
    EXPECT_TRUE(SameBytes(a.radiance, b.radiance)) << i;
    EXPECT_TRUE(SameBytes(a.points, b.points)) << i;
    const View c = best.Render(scene.Camera(), scene.T_map_cam(i), vo);
    differs_at_best += SameBytes(a.depth, c.depth) ? 0 : 1;
  }
  std::printf("Embree's best ISA on this CPU rendered %d of 3 depth maps differently\n",
              differs_at_best);
}

TEST(SynthTest, SameSeedGivesIdenticalFilesAndAnotherSeedAnotherTown) {
  SynthOptions o;
  o.preset = Preset::kShort;
  o.frames = 3;
  o.width = 320;
  o.height = 96;
  o.surface_every = 2;
  const fs::path a = testing::TempDir("a"), b = testing::TempDir("b"), c = testing::TempDir("c");
  WriteSynthSequence(a, o);
  WriteSynthSequence(b, o);
  size_t files = 0;
  for (const auto& e : fs::recursive_directory_iterator(a)) {
    if (!e.is_regular_file()) continue;
    const fs::path rel = fs::relative(e.path(), a);
    ASSERT_TRUE(fs::exists(b / rel)) << rel;
    EXPECT_EQ(ReadAll(e.path()), ReadAll(b / rel)) << rel;
    ++files;
  }
  EXPECT_EQ(files, 3u * 7 + 5);  // 7 channels per frame; calib, times, poses, synth.json, surface
  o.seed = 2;
  WriteSynthSequence(c, o);
  EXPECT_NE(ReadAll(a / "sequences/00/image_2/000001.png"), ReadAll(c / "sequences/00/image_2/000001.png"));
  TownOptions t1, t2;
  t2.seed = 2;
  const Town town1 = BuildTown(t1, {0, 0}, {2, 1}), town2 = BuildTown(t2, {0, 0}, {2, 1});
  EXPECT_NE(town1.NumTriangles(), town2.NumTriangles());
}

TEST(SynthTest, WritesTheKittiLayoutThatTheReaderLoads) {
  SynthOptions o;
  o.preset = Preset::kShort;
  o.frames = 4;
  o.width = 320;
  o.height = 96;
  const fs::path dir = testing::TempDir("kitti");
  const SynthSummary s = WriteSynthSequence(dir, o);
  EXPECT_EQ(s.frames, 4u);
  EXPECT_GT(s.surface_points, 1000u);
  const SynthScene scene(o);
  for (const fs::path& p : {dir, dir / "sequences" / "00"}) {
    const auto seq = io::OpenSequence(p);
    ASSERT_EQ(seq->NumFrames(), 4u);
    EXPECT_EQ(seq->Format(), "kitti-odometry");
    EXPECT_NEAR(seq->Baseline(), 0.54, 1e-9);
    EXPECT_NEAR(seq->Camera().fx(), scene.Camera().fx(), 1e-6);
    EXPECT_NEAR(seq->Camera().cx(), scene.Camera().cx(), 1e-6);
    EXPECT_NEAR(seq->Timestamp(3), 0.3, 1e-9);
    for (io::Channel ch : {io::Channel::kColor, io::Channel::kRight, io::Channel::kDepth, io::Channel::kLidar,
                           io::Channel::kGroundTruth}) {
      EXPECT_TRUE(seq->Has(ch)) << io::ChannelName(ch);
    }
    const SynthFrame f = scene.RenderFrame(2);
    const io::Frame fr = seq->LoadFrame(2);
    ASSERT_TRUE(fr.T_world_cam.has_value());
    EXPECT_LT((fr.T_world_cam->Matrix() - f.T_world_cam.Matrix()).norm(), 1e-6);
    ASSERT_FALSE(fr.depth.empty());
    EXPECT_LT(cv::norm(fr.depth, f.depth, cv::NORM_INF), 1.0 / 256);
    EXPECT_EQ(cv::norm(fr.color, f.left_bgr, cv::NORM_INF), 0.0);
    const auto T = seq->T_cam_lidar();
    ASSERT_TRUE(T.has_value());
    EXPECT_LT((T->Matrix() - SynthScene::T_cam_lidar().Matrix()).norm(), 1e-9);
    const auto scan = seq->LoadLidar(2);
    ASSERT_TRUE(scan.has_value());
    EXPECT_EQ(scan->points.size(), f.lidar.size());
  }
  const io::PointCloud cloud = io::ReadPly(dir / "sequences/00/surface.ply");
  EXPECT_EQ(cloud.size(), s.surface_points);
  ASSERT_EQ(cloud.normals.size(), cloud.size());
  // Surface points lie in front of the first camera, within the surface range.
  size_t near = 0;
  for (const auto& p : cloud.points) near += p.norm() < 45.0f;
  EXPECT_GT(near, cloud.size() * 9 / 10);
}

TEST(SynthTest, RefusesForeignFoldersAndReplacesItsOwnOutput) {
  SynthOptions o;
  o.preset = Preset::kShort;
  o.frames = 2;
  o.width = 64;
  o.height = 32;
  o.lidar = false;
  const fs::path dir = testing::TempDir("foreign");
  { std::ofstream(dir / "notes.txt") << "precious"; }
  EXPECT_THROW(WriteSynthSequence(dir, o), io::IoError);
  EXPECT_EQ(ReadAll(dir / "notes.txt"), "precious");
  const fs::path own = testing::TempDir("own");
  o.frames = 3;
  WriteSynthSequence(own, o);
  o.frames = 2;
  WriteSynthSequence(own, o);
  EXPECT_FALSE(fs::exists(own / "sequences/00/image_0/000002.png"));  // no stale frame
  EXPECT_TRUE(fs::exists(own / "sequences/00/image_0/000001.png"));
  SynthOptions bad;
  bad.width = 10;
  EXPECT_THROW(bad.Check(), std::invalid_argument);
  bad = SynthOptions();
  bad.realism.vignetting = 2;
  EXPECT_THROW(bad.Check(), std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::synth
