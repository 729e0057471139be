#include "dense/frame_to_model_tracker.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <limits>
#include <tuple>

#include "dense/test_scene.h"

namespace hsdslam::dense {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

const SE3 kT(SO3::Exp(Vec3(0.05, -0.1, 0.03)), Vec3(0.1, -0.05, 0.2));

TEST(Tracker, IcpJacobianMatchesNumeric) {
  const Eigen::Vector3d v_live(0.3, -0.2, 2.0), v_model(0.45, -0.3, 2.1);
  const Eigen::Vector3d n = Eigen::Vector3d(0.2, -0.3, -1.0).normalized();
  Vec6 J;
  IcpResidual(kT, v_live, v_model, n, &J);
  const double eps = 1e-6;
  for (int k = 0; k < 6; ++k) {
    Vec6 d = Vec6::Zero();
    d[k] = eps;
    const double rp = IcpResidual(SE3::Exp(d) * kT, v_live, v_model, n, nullptr);
    const double rm = IcpResidual(SE3::Exp(-d) * kT, v_live, v_model, n, nullptr);
    EXPECT_NEAR(J[k], (rp - rm) / (2 * eps), 1e-6) << k;
  }
}

TEST(Tracker, PhotometricJacobianMatchesNumeric) {
  // The image samples a smooth function; the numeric derivative is taken of that function
  // itself, so it checks the chain rule (projection, pose) and the gradient images together.
  const geometry::PinholeCamera cam(120, 90, 100, 100, 60, 45);
  auto f = [](double x, double y) { return 0.5 + 0.3 * std::sin(0.05 * x) * std::cos(0.04 * y); };
  cv::Mat I(90, 120, CV_32F);
  for (int y = 0; y < 90; ++y) {
    for (int x = 0; x < 120; ++x) I.at<float>(y, x) = static_cast<float>(f(x, y));
  }
  cv::Mat gx, gy;
  ImageGradients(I, &gx, &gy);
  const Eigen::Vector3d v_live(0.1, 0.05, 1.8);
  const double i_live = 0.4;
  auto residual = [&](const SE3& T) {
    const Eigen::Vector3d p = T * v_live;
    return f(cam.fx() * p.x() / p.z() + cam.cx(), cam.fy() * p.y() / p.z() + cam.cy()) - i_live;
  };
  double r = 0.0;
  Vec6 J;
  ASSERT_TRUE(PhotometricResidual(kT, v_live, i_live, I, gx, gy, cam, &r, &J));
  EXPECT_NEAR(r, residual(kT), 1e-3);
  const double eps = 1e-6;
  for (int k = 0; k < 6; ++k) {
    Vec6 d = Vec6::Zero();
    d[k] = eps;
    const double numeric = (residual(SE3::Exp(d) * kT) - residual(SE3::Exp(-d) * kT)) / (2 * eps);
    EXPECT_NEAR(J[k], numeric, 0.01 * std::abs(numeric) + 1e-4) << k;
  }
  // Outside the image: no residual.
  EXPECT_FALSE(PhotometricResidual(SE3(), Eigen::Vector3d(10, 0, 1), 0.4, I, gx, gy, cam, &r, &J));
}

TEST(Tracker, OptionsCheck) {
  TrackerOptions o;
  EXPECT_NO_THROW(o.Check());
  o.iterations = {0, 5, 4};
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.icp_max_angle_deg = 95;
  EXPECT_THROW(FrameToModelTracker{o}, std::invalid_argument);
  o = {};
  o.early_refusal_cov_factor = 0.5;  // would refuse frames the final gate passes
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o.early_refusal_cov_factor = 0.0;
  EXPECT_NO_THROW(o.Check());
  o.early_refusal_jump_factor = 0.5;
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

class TrackerScene : public ::testing::Test {
 protected:
  // Builds a model of the room from frames at T0 and renders its prediction at T0.
  void SetUp() override {
    cv::Mat depth, bgr;
    for (int k = 0; k < 3; ++k) {
      room_.Render(cam_, T0_, &depth, &bgr);
      const InputFrame f = Preprocess(bgr, depth, cam_, {});
      Fuse(map_, f, Predict(map_, cam_, T0_, k, {}), cam_, T0_, k, {});
    }
    model_ = Predict(map_, cam_, T0_, 3, {});
  }
  // The room seen after a small motion from T0 (3.7 cm, 1.1 deg).
  InputFrame SmallMotionFrame() const {
    const SE3 T1 = T0_ * SE3(SO3::Exp(Vec3(0.01, -0.015, 0.008)), Vec3(0.02, -0.01, 0.03));
    cv::Mat depth, bgr;
    room_.Render(cam_, T1, &depth, &bgr);
    return Preprocess(bgr, depth, cam_, {});
  }
  testing::BoxRoom room_;
  geometry::PinholeCamera cam_{320, 240, 250, 250, 159.5, 119.5};
  SE3 T0_{SO3::Exp(Vec3(0.1, 0.3, 0.05)), Vec3(0.3, -0.2, 0.1)};
  SurfelMap map_;
  ModelPrediction model_;
};

TEST_F(TrackerScene, RecoversAKnownSmallMotion) {
  const SE3 motion(SO3::Exp(Vec3(0.01, -0.015, 0.008)), Vec3(0.02, -0.01, 0.03));
  const SE3 T1 = T0_ * motion;
  cv::Mat depth, bgr;
  room_.Render(cam_, T1, &depth, &bgr);
  const InputFrame f = Preprocess(bgr, depth, cam_, {});
  const FrameToModelTracker tracker;
  const TrackingResult res = tracker.Track(f, model_, T0_, T0_, cam_);
  ASSERT_TRUE(res.ok) << res.failure;
  const SE3 err = T1.Inverse() * res.T_world_cam;
  EXPECT_LT(err.Translation().norm(), 1e-3);
  EXPECT_LT(err.Rotation().AngleRad() * 180 / M_PI, 0.05);
  EXPECT_GT(res.icp_inliers, 320 * 240 / 2);
  EXPECT_LT(res.icp_rms, 0.005);
  std::printf("tracking error: %.4f mm, %.5f deg; icp rms %.5f m, %d icp / %d rgb rows\n",
              1e3 * err.Translation().norm(), err.Rotation().AngleRad() * 180 / M_PI, res.icp_rms,
              res.icp_inliers, res.rgb_inliers);
}

TEST_F(TrackerScene, RotationPrealignmentAlsoConverges) {
  const SE3 motion(SO3::Exp(Vec3(0.0, 0.03, 0.0)), Vec3(0.005, 0, 0.0));
  const SE3 T1 = T0_ * motion;
  cv::Mat depth, bgr;
  room_.Render(cam_, T1, &depth, &bgr);
  TrackerOptions o;
  o.rotation_prealign = true;
  const TrackingResult res =
      FrameToModelTracker(o).Track(Preprocess(bgr, depth, cam_, {}), model_, T0_, T0_, cam_);
  ASSERT_TRUE(res.ok) << res.failure;
  const SE3 err = T1.Inverse() * res.T_world_cam;
  EXPECT_LT(err.Translation().norm(), 1e-3);
  EXPECT_LT(err.Rotation().AngleRad() * 180 / M_PI, 0.05);
}

TEST_F(TrackerScene, InvalidDepthIsReportedAsFailure) {
  cv::Mat depth, bgr;
  room_.Render(cam_, T0_, &depth, &bgr);
  const FrameToModelTracker tracker;
  cv::Mat nan_depth(depth.size(), CV_32F, cv::Scalar(std::numeric_limits<float>::quiet_NaN()));
  TrackingResult res = tracker.Track(Preprocess(bgr, nan_depth, cam_, {}), model_, T0_, T0_, cam_);
  EXPECT_FALSE(res.ok);
  EXPECT_NE(res.failure.find("valid depth"), std::string::npos) << res.failure;
  EXPECT_TRUE(res.T_world_cam.Matrix().isApprox(T0_.Matrix()));
  // A depth map far from the model (a wall 0.5 m away everywhere) does not pass either.
  cv::Mat wrong(depth.size(), CV_32F, cv::Scalar(0.5f));
  res = tracker.Track(Preprocess(bgr, wrong, cam_, {}), model_, T0_, T0_, cam_);
  EXPECT_FALSE(res.ok);
}

// The Gauss-Newton normal equations Track solves are those of the cost it reports: the gradient
// matches central differences of Evaluate's cost (which runs the production rows), and the
// Gauss-Newton step lowers that cost.
TEST_F(TrackerScene, GaussNewtonStepsFollowTheCost) {
  const SE3 motion(SO3::Exp(Vec3(0.004, -0.006, 0.003)), Vec3(0.01, -0.004, 0.012));
  cv::Mat depth, bgr;
  room_.Render(cam_, T0_ * motion, &depth, &bgr);
  const InputFrame f = Preprocess(bgr, depth, cam_, {});
  TrackerOptions o;
  o.w_rgb = 0.1f;
  o.require_lower_cost = true;  // Track then reports the cost at its initial pose too
  const FrameToModelTracker tracker(o);
  // Left increments in the model camera frame (see IcpResidual).
  auto moved = [&](const Vec6& xi) { return T0_ * SE3::Exp(xi); };
  const TrackingCost at = tracker.Evaluate(f, model_, T0_, moved(Vec6::Zero()), cam_);
  ASSERT_GT(at.icp_inliers, 320 * 240 / 2);
  ASSERT_GT(at.rgb_inliers, 320 * 240 / 2);
  EXPECT_EQ(at.live_points, static_cast<int>(f.valid_pixels));  // every ICP candidate counts
  const double eps = 1e-5;
  for (int k = 0; k < 6; ++k) {
    Vec6 d = Vec6::Zero();
    d[k] = eps;
    const double numeric = (tracker.Evaluate(f, model_, T0_, moved(d), cam_).cost -
                            tracker.Evaluate(f, model_, T0_, moved(-d), cam_).cost) /
                           (2 * eps);
    EXPECT_NEAR(2.0 * at.gradient[k], numeric, 0.03 * std::abs(numeric) + 0.02 * at.gradient.norm())
        << k;
  }
  const Vec6 step = at.hessian.ldlt().solve(-at.gradient);
  const TrackingCost after = tracker.Evaluate(f, model_, T0_, moved(step), cam_);
  EXPECT_LT(after.cost, 0.5 * at.cost);
  // Track starts where Evaluate did and reports both costs.
  const TrackingResult r = tracker.Track(f, model_, T0_, T0_, cam_);
  ASSERT_TRUE(r.ok) << r.failure;
  EXPECT_NEAR(r.cost_init, at.cost, 1e-6 * at.cost);
  EXPECT_LT(r.cost, 0.5 * r.cost_init);
}

// With every direction pinned down (the box room), keeping the initial pose where the model is
// degenerate changes nothing: the same pose, bit for bit.
TEST_F(TrackerScene, KeepInitialIsThePlainSolveWhenNothingIsDegenerate) {
  const SE3 motion(SO3::Exp(Vec3(0.01, -0.015, 0.008)), Vec3(0.02, -0.01, 0.03));
  cv::Mat depth, bgr;
  room_.Render(cam_, T0_ * motion, &depth, &bgr);
  const InputFrame f = Preprocess(bgr, depth, cam_, {});
  TrackerOptions keep;
  keep.degenerate_directions = DegenerateDirections::kKeepInitial;
  const TrackingResult plain = FrameToModelTracker().Track(f, model_, T0_, T0_, cam_);
  const TrackingResult kept = FrameToModelTracker(keep).Track(f, model_, T0_, T0_, cam_);
  ASSERT_TRUE(plain.ok && kept.ok) << plain.failure << kept.failure;
  EXPECT_EQ(kept.constrained_directions, 6);
  EXPECT_EQ(plain.T_world_cam.Matrix(), kept.T_world_cam.Matrix());
}

// A flat wall 2 m ahead, fused three times at T0; the camera then moved 3 cm towards it and 5 cm
// sideways, and the guess knows 2 cm of the latter.
struct FlatWall {
  FlatWall() {
    for (int k = 0; k < 3; ++k) {
      const InputFrame f = Preprocess(bgr, cv::Mat(240, 320, CV_32F, cv::Scalar(2.0f)), cam, {});
      Fuse(map, f, Predict(map, cam, T0, k, {}), cam, T0, k, {});
    }
    model = Predict(map, cam, T0, 3, {});
    live = Preprocess(bgr, cv::Mat(240, 320, CV_32F, cv::Scalar(1.97f)), cam, {});
  }
  const geometry::PinholeCamera cam{320, 240, 250, 250, 159.5, 119.5};
  const cv::Mat bgr = cv::Mat(240, 320, CV_8UC3, cv::Scalar(128, 128, 128));
  const SE3 T0;
  const SE3 T_init{SO3(), Vec3(0.02, 0.0, 0.0)};
  SurfelMap map;
  ModelPrediction model;
  InputFrame live;
};

// The wall pins down the translation along its normal and the two tilts, nothing else. Plain
// tracking refuses the frame; kKeepInitial corrects the constrained directions and keeps the
// initial pose's sideways offset (which the wall cannot tell), instead of sliding anywhere.
TEST(Tracker, KeepInitialRefinesOnlyWhatTheModelConstrains) {
  const FlatWall w;
  const auto& [cam, model, live, T0, T_init] = std::tie(w.cam, w.model, w.live, w.T0, w.T_init);
  const TrackingResult plain = FrameToModelTracker().Track(live, model, T0, T_init, cam);
  EXPECT_FALSE(plain.ok);
  EXPECT_EQ(plain.why, TrackingFailure::kPoorlyConstrained) << plain.failure;
  TrackerOptions keep;
  keep.degenerate_directions = DegenerateDirections::kKeepInitial;
  const TrackingResult kept = FrameToModelTracker(keep).Track(live, model, T0, T_init, cam);
  ASSERT_TRUE(kept.ok) << kept.failure;
  EXPECT_EQ(kept.constrained_directions, 3);
  EXPECT_LE(kept.max_cov_diag, keep.max_cov_diag);
  const Vec3 t = kept.T_world_cam.Translation();
  EXPECT_NEAR(t.z(), 0.03, 1e-3);
  EXPECT_NEAR(t.x(), 0.02, 1e-6);  // kept: the wall does not constrain it
  EXPECT_NEAR(t.y(), 0.0, 1e-6);
  EXPECT_LT(kept.T_world_cam.Rotation().AngleRad(), 1e-4);
  // A guess with nothing to refine against (no model) is still refused, not passed through.
  EXPECT_FALSE(FrameToModelTracker(keep).Track(live, ModelPrediction{}, T0, T_init, cam).ok);
}

// `early` refused for `why` before the full-resolution steps (no evaluation at a final pose, the
// pose left at the guess), `late` for the same reason after them.
void ExpectRefusedBeforeAndAfterTheSteps(const TrackingResult& early, const TrackingResult& late,
                                         TrackingFailure why, const SE3& T_guess) {
  ASSERT_FALSE(early.ok || late.ok);
  EXPECT_EQ(early.why, why) << early.failure;
  EXPECT_EQ(late.why, why) << late.failure;
  const std::string before = "before the full-resolution steps";
  EXPECT_NE(early.failure.find(before), std::string::npos) << early.failure;
  EXPECT_EQ(late.failure.find(before), std::string::npos) << late.failure;
  EXPECT_LE(early.iterations, late.iterations);
  EXPECT_EQ(early.cost, 0.0);
  EXPECT_GT(late.cost, 0.0);
  EXPECT_EQ(early.T_world_cam.Matrix(), T_guess.Matrix());
}

// The flat wall of the test above leaves three directions free whatever the steps do: the frame
// is refused before the full-resolution steps, where the check without it refuses it after them.
// A frame that passes is not touched: the same pose, cost and steps bit for bit.
TEST(Tracker, EarlyRefusalSkipsTheFullResolutionStepsOnly) {
  const FlatWall w;
  const auto& [cam, model, live, T0, T_init] = std::tie(w.cam, w.model, w.live, w.T0, w.T_init);
  TrackerOptions late;
  late.early_refusal_cov_factor = 0.0;
  late.require_lower_cost = true;
  TrackerOptions early = late;
  early.early_refusal_cov_factor = 2.0;
  const TrackingResult a = FrameToModelTracker(early).Track(live, model, T0, T_init, cam);
  const TrackingResult b = FrameToModelTracker(late).Track(live, model, T0, T_init, cam);
  ExpectRefusedBeforeAndAfterTheSteps(a, b, TrackingFailure::kPoorlyConstrained, T_init);
  EXPECT_GT(a.icp_inliers, 320 * 240 / 2);
  EXPECT_EQ(a.cost_init, 0.0);
  EXPECT_GT(b.cost_init, 0.0);
}

TEST_F(TrackerScene, EarlyRefusalLeavesAFrameThatPassesAsItWas) {
  const InputFrame f = SmallMotionFrame();
  TrackerOptions late;
  late.early_refusal_cov_factor = 0.0;
  late.require_lower_cost = true;
  TrackerOptions early = late;
  early.early_refusal_cov_factor = 1.0;  // the tightest allowed
  early.early_refusal_jump_factor = 1.0;
  const TrackingResult a = FrameToModelTracker(early).Track(f, model_, T0_, T0_, cam_);
  const TrackingResult b = FrameToModelTracker(late).Track(f, model_, T0_, T0_, cam_);
  ASSERT_TRUE(a.ok && b.ok) << a.failure << b.failure;
  EXPECT_EQ(a.T_world_cam.Matrix(), b.T_world_cam.Matrix());
  EXPECT_EQ(a.iterations, b.iterations);
  EXPECT_EQ(a.cost, b.cost);
  EXPECT_EQ(a.cost_init, b.cost_init);
  EXPECT_EQ(a.max_cov_diag, b.max_cov_diag);
}

// A 3.7 cm motion against a 1 cm jump gate: with the jump factor at 2 the coarse levels have
// already moved the pose past 2 cm, so the frame is refused there; without it, after the steps.
TEST_F(TrackerScene, EarlyJumpRefusalComesBeforeTheFullResolutionSteps) {
  const InputFrame f = SmallMotionFrame();
  TrackerOptions late;
  late.max_translation_jump_m = 0.01f;
  TrackerOptions early = late;
  early.early_refusal_jump_factor = 2.0;
  const TrackingResult a = FrameToModelTracker(early).Track(f, model_, T0_, T0_, cam_);
  const TrackingResult b = FrameToModelTracker(late).Track(f, model_, T0_, T0_, cam_);
  ExpectRefusedBeforeAndAfterTheSteps(a, b, TrackingFailure::kJump, T0_);
}

TEST(Tracker, RelativeInformationScalesRotationsByTheRange) {
  Mat6 H = Vec6(1, 1, 1, 4, 4, 4).asDiagonal();  // range 2 m: S H S is the identity
  EXPECT_NEAR(RangeScaling(H)[3], 0.5, 1e-12);
  EXPECT_NEAR(RelativeInformation(H), 1.0, 1e-12);
  H(2, 2) = 1e-3;                                    // the forward translation barely pinned down
  EXPECT_NEAR(RelativeInformation(H), 1e-3, 1e-12);  // S H S = diag(1, 1, 1e-3, 2/3, 2/3, 2/3)
  EXPECT_EQ(RelativeInformation(Mat6::Zero()), 0.0);
  H(0, 0) = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(RelativeInformation(H), 0.0);
  TrackerOptions o;
  o.min_relative_information = 1.0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

// A wall 2 m away with a 2 cm ripple: its slopes pin the sideways translations and the roll about
// the optical axis down some 30 times less than the distance to the wall, yet inside the
// covariance gate. The relative test finds them: kReject refuses the frame, kKeepInitial
// keeps the guess's sideways offset and still corrects the distance.
TEST(Tracker, RelativeTestFindsWeaklyPinnedDirections) {
  const geometry::PinholeCamera cam(320, 240, 250, 250, 159.5, 119.5);
  const cv::Mat bgr(240, 320, CV_8UC3, cv::Scalar(128, 128, 128));
  auto wall = [&](const Vec3& c) {  // depth seen from a camera at c looking along +z
    cv::Mat depth(240, 320, CV_32F);
    for (int v = 0; v < 240; ++v) {
      for (int u = 0; u < 320; ++u) {
        const Vec3 d((u - 159.5) / 250, (v - 119.5) / 250, 1.0);
        double t = 2.0 - c.z();
        for (int it = 0; it < 8; ++it) {  // the ripple's surface z = 2 + a (sin kx + sin ky)
          const Vec3 p = c + t * d;
          t = 2.0 + 0.02 * (std::sin(12.0 * p.x()) + std::sin(12.0 * p.y())) - c.z();
        }
        depth.at<float>(v, u) = static_cast<float>(t);
      }
    }
    return depth;
  };
  SurfelMap map;
  const SE3 T0;
  for (int k = 0; k < 3; ++k) {
    Fuse(map, Preprocess(bgr, wall(Vec3::Zero()), cam, {}), Predict(map, cam, T0, k, {}), cam, T0,
         k, {});
  }
  const ModelPrediction model = Predict(map, cam, T0, 3, {});
  const InputFrame live = Preprocess(bgr, wall(Vec3(0.01, 0.0, 0.03)), cam, {});
  const SE3 T_init(SO3(), Vec3(0.02, 0.0, 0.0));
  const TrackingResult plain = FrameToModelTracker().Track(live, model, T0, T_init, cam);
  ASSERT_TRUE(plain.ok) << plain.failure;
  EXPECT_GT(plain.relative_information, 0.0);
  EXPECT_LT(plain.relative_information, 0.1);
  TrackerOptions o;
  o.min_relative_information = 0.1;
  const TrackingResult refused = FrameToModelTracker(o).Track(live, model, T0, T_init, cam);
  EXPECT_FALSE(refused.ok);
  EXPECT_EQ(refused.why, TrackingFailure::kPoorlyConstrained);
  EXPECT_NE(refused.failure.find("relative information"), std::string::npos) << refused.failure;
  o.degenerate_directions = DegenerateDirections::kKeepInitial;
  const TrackingResult kept = FrameToModelTracker(o).Track(live, model, T0, T_init, cam);
  ASSERT_TRUE(kept.ok) << kept.failure;
  EXPECT_EQ(kept.constrained_directions, 3);
  const Vec3 t = kept.T_world_cam.Translation();
  EXPECT_NEAR(t.z(), 0.03, 2e-3);
  EXPECT_NEAR(t.x(), 0.02, 2e-3);  // the guess's, not the true 0.01
  EXPECT_NEAR(t.y(), 0.0, 2e-3);
}

// Whitened rows: with a relative noise model the Huber threshold and the RMS gate read in
// standard deviations, so the same far-field misfit passes a coarse source and fails a fine one.
TEST_F(TrackerScene, GatesReadWhitenedResiduals) {
  cv::Mat depth, bgr;
  room_.Render(cam_, T0_, &depth, &bgr);
  cv::Mat noisy = depth.clone();
  // A smooth 2 % ripple, as a network's depth might have.
  for (int v = 0; v < noisy.rows; ++v) {
    for (int u = 0; u < noisy.cols; ++u) {
      noisy.at<float>(v, u) *= 1.0f + 0.02f * std::sin(0.02f * u) * std::cos(0.03f * v);
    }
  }
  const InputFrame f = Preprocess(bgr, noisy, cam_, {});
  TrackerOptions coarse;
  coarse.w_rgb = 0.0f;
  coarse.noise = io::DepthNoiseModel::Relative(0.03);
  coarse.max_icp_rms_sigma = 2.0f;
  coarse.max_translation_jump_m = 1.0f;
  const TrackingResult ok = FrameToModelTracker(coarse).Track(f, model_, T0_, T0_, cam_);
  EXPECT_TRUE(ok.ok) << ok.failure;
  EXPECT_LT(ok.icp_rms_sigma, 1.0);
  TrackerOptions fine = coarse;
  fine.noise = io::DepthNoiseModel::Relative(0.001);
  const TrackingResult bad = FrameToModelTracker(fine).Track(f, model_, T0_, T0_, cam_);
  EXPECT_FALSE(bad.ok);
  EXPECT_EQ(bad.why, TrackingFailure::kLargeResidual) << bad.failure;
  EXPECT_GT(bad.icp_rms_sigma, 2.0);
}

}  // namespace
}  // namespace hsdslam::dense
