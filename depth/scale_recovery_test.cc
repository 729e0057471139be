#include "depth/scale_recovery.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

namespace hsdslam::depth {
namespace {

// KITTI-like camera 1.65 m above a flat road, with a box standing on the road ahead.
geometry::PinholeCamera KittiLikeCamera() {
  return geometry::PinholeCamera(1242, 375, 721.5, 721.5, 609.6, 172.9);
}

cv::Mat PlaneAndBoxDepth(const geometry::PinholeCamera& cam, double height) {
  cv::Mat d = cv::Mat::zeros(cam.height(), cam.width(), CV_32F);
  for (int v = 0; v < cam.height(); ++v) {
    for (int u = 0; u < cam.width(); ++u) {
      const double y = (v - cam.cy()) / cam.fy();  // ray direction (x, y, 1)
      const double x = (u - cam.cx()) / cam.fx();
      double z = 0;
      if (y > 1e-3) z = height / y;  // road
      // Box: front face at z = 12 m, x in [-1, 1.5], from the road up to 1.5 m above it.
      const double zb = 12.0;
      const double xb = x * zb, yb = y * zb;
      if (xb > -1.0 && xb < 1.5 && yb < height && yb > height - 1.5 && (z == 0 || z > zb)) z = zb;
      if (z > 80) z = 0;
      d.at<float>(v, u) = static_cast<float>(z);
    }
  }
  return d;
}

TEST(ScaleRecovery, LeastSquaresAndMedianRatio) {
  cv::Mat ref(10, 10, CV_32F);
  cv::randu(ref, 1.0, 20.0);
  const cv::Mat d = ref * 0.25;
  EXPECT_NEAR(*LeastSquaresScale(d, ref), 4.0, 1e-5);
  EXPECT_NEAR(*MedianRatioScale(d, ref), 4.0, 1e-5);
  EXPECT_NEAR(*RelativeLeastSquaresScale(d, ref), 4.0, 1e-5);
  // Too few pairs: no estimate rather than a wild one.
  cv::Mat sparse = cv::Mat::zeros(10, 10, CV_32F);
  sparse.at<float>(3, 3) = 5.0f;
  EXPECT_FALSE(LeastSquaresScale(d, sparse).has_value());
  EXPECT_FALSE(MedianRatioScale(d, sparse).has_value());
  // max_depth drops far reference pixels.
  EXPECT_FALSE(LeastSquaresScale(d, ref, 0.5).has_value());
  EXPECT_THROW(LeastSquaresScale(d, cv::Mat::zeros(5, 5, CV_32F)), std::invalid_argument);
}

TEST(ScaleRecovery, GroundPlaneOnExactDepth) {
  const auto cam = KittiLikeCamera();
  const cv::Mat d = PlaneAndBoxDepth(cam, 1.65);
  const auto plane = FitGroundPlane(d, cam, GroundPlaneOptions{});
  ASSERT_TRUE(plane.has_value());
  EXPECT_NEAR(plane->height, 1.65, 1e-3);
  EXPECT_NEAR(plane->normal.y(), -1.0, 1e-4);
}

// A street seen from the right lane: road 1.65 m below the camera up to a kerb 2 m to the right,
// a 0.15 m pavement beyond it, a facade 6 m to the right. The kerb is higher than the RANSAC
// threshold (6 % of 1.65 m) but lower than twice it, so a plane tilted across road and pavement
// holds more points within the threshold than the road does.
cv::Mat RoadKerbAndPavementDepth(const geometry::PinholeCamera& cam) {
  const double road = 1.65, pavement = 1.50, kerb_x = 2.0, facade_x = 6.0;
  cv::Mat d = cv::Mat::zeros(cam.height(), cam.width(), CV_32F);
  for (int v = 0; v < cam.height(); ++v) {
    for (int u = 0; u < cam.width(); ++u) {
      const double y = (v - cam.cy()) / cam.fy();  // ray direction (x, y, 1)
      const double x = (u - cam.cx()) / cam.fx();
      double z = y > 1e-3 ? road / y : 0.0;
      if (x > 0 && (z == 0 || x * z > kerb_x)) {  // beyond the kerb line before the road
        const double zk = kerb_x / x;             // the kerb's face
        const double zp = y > 1e-3 ? pavement / y : 0.0;
        if (y * zk > pavement) {
          z = zk;
        } else if (zp > 0 && x * zp < facade_x) {
          z = zp;
        } else {
          z = facade_x / x;
        }
      }
      if (z > 80) z = 0;
      d.at<float>(v, u) = static_cast<float>(z);
    }
  }
  return d;
}

TEST(ScaleRecovery, GroundPlaneIsTheRoadNotTheKerb) {
  const auto cam = KittiLikeCamera();
  const cv::Mat d = RoadKerbAndPavementDepth(cam);
  for (const bool level : {false, true}) {
    GroundPlaneOptions o;
    o.fixed_normal = level;
    const auto plane = FitGroundPlane(d, cam, o);
    ASSERT_TRUE(plane.has_value());
    EXPECT_NEAR(plane->height, 1.65, 0.005) << (level ? "level" : "fitted normal");
    EXPECT_NEAR(plane->normal.y(), -1.0, 1e-5);
  }
}

// Network-like depth: true depth times an unknown scale, with multiplicative noise, blurred edges
// and holes. Ground-plane recovery must bring the global scale error under 3%.
TEST(ScaleRecovery, GroundPlaneRecoversScaleOfNoisyDepth) {
  const auto cam = KittiLikeCamera();
  const cv::Mat truth = PlaneAndBoxDepth(cam, 1.65);
  std::mt19937 rng(3);
  std::normal_distribution<float> noise(0.0f, 0.03f);
  std::uniform_real_distribution<float> u01(0.0f, 1.0f);
  ScaleRecoveryOptions opt;
  opt.method = ScaleMethod::kGround;
  opt.camera_height = 1.65;
  opt.window = 5;
  ScaleRecovery recovery(opt);
  double last_applied = 0;
  for (int frame = 0; frame < 6; ++frame) {
    const double true_scale = 0.37;  // the network's depth is 0.37 x metric
    cv::Mat d = truth * true_scale;
    for (int v = 0; v < d.rows; ++v) {
      for (int c = 0; c < d.cols; ++c) {
        float& p = d.at<float>(v, c);
        if (u01(rng) < 0.1f) p = 0.0f;  // holes
        else p *= 1.0f + noise(rng);
      }
    }
    const FrameScale fs = recovery.Next(d, cv::Mat(), cam);
    ASSERT_TRUE(fs.frame_scale.has_value());
    last_applied = fs.applied;
    // The scaled map is metric: its median ratio to the truth is within 3% of 1.
    EXPECT_NEAR(*MedianRatioScale(d, truth), 1.0, 0.03) << "frame " << frame;
  }
  EXPECT_NEAR(last_applied * 0.37, 1.0, 0.03);
}

TEST(ScaleRecovery, GroundPlaneNeedsAGroundLikePlane) {
  const auto cam = KittiLikeCamera();
  // A wall facing the camera: normal along z, not up.
  const cv::Mat wall(cam.height(), cam.width(), CV_32F, cv::Scalar(10.0f));
  EXPECT_FALSE(FitGroundPlane(wall, cam, GroundPlaneOptions{}).has_value());
  EXPECT_FALSE(FitGroundPlane(cv::Mat::zeros(cam.height(), cam.width(), CV_32F), cam,
                              GroundPlaneOptions{})
                   .has_value());
  GroundPlaneOptions bad;
  bad.band_top = 0.9;
  bad.band_bottom = 0.5;
  EXPECT_THROW(bad.Check(), std::invalid_argument);
  EXPECT_THROW(GroundPlaneScale(wall, cam, 0.0, GroundPlaneOptions{}), std::invalid_argument);
}

TEST(ScaleRecovery, AffineFitOfInverseDepth) {
  cv::Mat ref(20, 20, CV_32F);
  cv::randu(ref, 2.0, 50.0);
  // Raw output x with 1/d = 0.2 * x + 0.01  ->  x = (1/d - 0.01) / 0.2.
  cv::Mat x(ref.size(), CV_32F);
  for (int i = 0; i < 400; ++i) x.at<float>(i) = (1.0f / ref.at<float>(i) - 0.01f) / 0.2f;
  AffineFitter fitter(true);
  fitter.Add(x, ref);
  const AffineFit fit = fitter.Solve();
  EXPECT_NEAR(fit.scale, 0.2, 1e-4);
  EXPECT_NEAR(fit.shift, 0.01, 1e-5);
  const cv::Mat d = fitter.Apply(x, fit);
  EXPECT_LT(cv::norm(d, ref, cv::NORM_INF), 1e-2);
  AffineFitter empty(false);
  EXPECT_THROW(empty.Solve(), std::runtime_error);
}

TEST(ScaleRecovery, SmootherIsAWindowMedian) {
  ScaleSmoother s(3);
  EXPECT_FALSE(s.Current().has_value());
  s.Add(1.0);
  s.Add(10.0);
  EXPECT_DOUBLE_EQ(*s.Current(), 5.5);
  s.Add(2.0);
  EXPECT_DOUBLE_EQ(*s.Current(), 2.0);
  s.Add(3.0);  // window drops the 1.0: {10, 2, 3}
  EXPECT_DOUBLE_EQ(*s.Current(), 3.0);
}

TEST(ScaleRecovery, OptionsAndMissingReference) {
  ScaleRecoveryOptions o;
  o.method = ScaleMethod::kGround;
  EXPECT_THROW(o.Check(), std::invalid_argument);  // no camera height
  o.method = ScaleMethod::kLidar;
  o.window = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  EXPECT_THROW(ParseScaleMethod("magic"), std::invalid_argument);
  EXPECT_EQ(ParseScaleMethod("sparse"), ScaleMethod::kSparse);
  // No reference for a LiDAR frame: the previous scale (here none: 1) is applied.
  o.window = 2;
  ScaleRecovery r(o);
  cv::Mat d(4, 4, CV_32F, cv::Scalar(2.0f));
  const auto cam = geometry::PinholeCamera(4, 4, 2, 2, 2, 2);
  const FrameScale fs = r.Next(d, cv::Mat(), cam);
  EXPECT_FALSE(fs.frame_scale.has_value());
  EXPECT_FALSE(fs.known);
  EXPECT_FLOAT_EQ(d.at<float>(1, 1), 2.0f);  // left unscaled
  // Once a frame has a scale, a frame without one reuses the window's median.
  ScaleRecoveryOptions o2 = o;
  o2.max_depth = 0;
  ScaleRecovery r2(o2);
  cv::Mat big(10, 10, CV_32F, cv::Scalar(2.0f)), big_ref(10, 10, CV_32F, cv::Scalar(6.0f));
  const auto cam10 = geometry::PinholeCamera(10, 10, 5, 5, 5, 5);
  EXPECT_NEAR(r2.Next(big, big_ref, cam10).applied, 3.0, 1e-6);
  cv::Mat next(10, 10, CV_32F, cv::Scalar(1.0f));
  const FrameScale again = r2.Next(next, cv::Mat(), cam10);
  EXPECT_TRUE(again.known);
  EXPECT_FALSE(again.frame_scale.has_value());
  EXPECT_NEAR(next.at<float>(0, 0), 3.0f, 1e-5);
}

}  // namespace
}  // namespace hsdslam::depth
