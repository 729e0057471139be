#include "sparse/optimizer.h"

#include <ceres/ceres.h>
#include <gtest/gtest.h>

#include <random>

#include "sparse/reprojection.h"
#include "sparse/test_scene.h"

namespace hsdslam::sparse {
namespace {

const Intrinsics kK{500.0, 510.0, 320.0, 240.0, 40.0};

geometry::SE3 SomePose() {
  return geometry::SE3(geometry::SO3::Exp(Eigen::Vector3d(0.1, -0.2, 0.05)),
                       Eigen::Vector3d(0.3, -0.1, 0.2));
}

void CheckJacobians(const Measurement& m) {
  const geometry::SE3 T = SomePose();
  const Eigen::Vector3d p(0.4, -0.3, 3.0);
  Eigen::Vector3d r;
  Eigen::Matrix<double, 3, 6> Jp;
  Eigen::Matrix3d Jx;
  ASSERT_TRUE(ReprojectionResidual(T, p, m, kK, &r, &Jp, &Jx));
  const double h = 1e-6;
  for (int k = 0; k < 6; ++k) {
    geometry::Vec6 d = geometry::Vec6::Zero();
    d(k) = h;
    Eigen::Vector3d rp, rm;
    ReprojectionResidual(geometry::SE3::Exp(d) * T, p, m, kK, &rp, nullptr, nullptr);
    ReprojectionResidual(geometry::SE3::Exp(-d) * T, p, m, kK, &rm, nullptr, nullptr);
    const Eigen::Vector3d num = (rp - rm) / (2 * h);
    EXPECT_LT((num - Jp.col(k)).norm(), 1e-5 * (1 + num.norm())) << "pose column " << k;
  }
  for (int k = 0; k < 3; ++k) {
    Eigen::Vector3d d = Eigen::Vector3d::Zero();
    d(k) = h;
    Eigen::Vector3d rp, rm;
    ReprojectionResidual(T, p + d, m, kK, &rp, nullptr, nullptr);
    ReprojectionResidual(T, p - d, m, kK, &rm, nullptr, nullptr);
    const Eigen::Vector3d num = (rp - rm) / (2 * h);
    EXPECT_LT((num - Jx.col(k)).norm(), 1e-5 * (1 + num.norm())) << "point column " << k;
  }
  if (!m.Stereo()) {
    EXPECT_EQ(r(2), 0.0);
    EXPECT_TRUE(Jp.row(2).isZero());
  }
}

TEST(Reprojection, MonoJacobiansMatchNumeric) { CheckJacobians({300.0, 200.0, -1.0, 0.8}); }

TEST(Reprojection, StereoJacobiansMatchNumeric) { CheckJacobians({300.0, 200.0, 290.0, 0.7}); }

TEST(Reprojection, ResidualValues) {
  const Eigen::Vector3d p(0.5, -0.25, 2.0);
  Measurement m{0, 0, 0, 0.5};
  m.u = kK.fx * 0.25 + kK.cx + 2.0;  // 2 px off
  m.v = kK.fy * -0.125 + kK.cy;
  m.u_right = kK.fx * 0.25 + kK.cx - kK.bf / 2.0;
  Eigen::Vector3d r;
  EXPECT_TRUE(ReprojectionResidual(geometry::SE3(), p, m, kK, &r, nullptr, nullptr));
  EXPECT_NEAR(r(0), -1.0, 1e-12);  // (projection - measurement) / sigma
  EXPECT_NEAR(r(1), 0.0, 1e-12);
  EXPECT_NEAR(r(2), 0.0, 1e-12);
  EXPECT_FALSE(ReprojectionResidual(geometry::SE3(), Eigen::Vector3d(0, 0, -1), m, kK, &r, nullptr,
                                    nullptr));
}

TEST(Reprojection, CeresCostsMatchTheResidualAndManifold) {
  const geometry::SE3 T = SomePose();
  const Eigen::Vector3d p(0.4, -0.3, 3.0);
  const Measurement m{300.0, 200.0, 290.0, 0.7};
  PoseParams x = ToParams(T);
  double point[3] = {p.x(), p.y(), p.z()};
  ReprojectionCost<3> cost(m, kK);
  const double* params[2] = {x.data(), point};
  double res[3];
  double Jpose[21], Jpoint[9];
  double* jac[2] = {Jpose, Jpoint};
  ASSERT_TRUE(cost.Evaluate(params, res, jac));
  Eigen::Vector3d r;
  Eigen::Matrix<double, 3, 6> Jp;
  Eigen::Matrix3d Jx;
  ReprojectionResidual(T, p, m, kK, &r, &Jp, &Jx);
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(res[i], r(i), 1e-12);
    for (int k = 0; k < 6; ++k) EXPECT_NEAR(Jpose[i * 7 + k], Jp(i, k), 1e-12);
    EXPECT_EQ(Jpose[i * 7 + 6], 0.0);
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(Jpoint[i * 3 + k], Jx(i, k), 1e-12);
  }
  // Behind the camera the costs fail, so that the solver rejects a step that puts a point there.
  const Eigen::Vector3d behind = T.Inverse() * Eigen::Vector3d(0.4, -0.3, -3.0);
  double point_behind[3] = {behind.x(), behind.y(), behind.z()};
  const double* params_behind[2] = {x.data(), point_behind};
  EXPECT_FALSE(cost.Evaluate(params_behind, res, jac));
  EXPECT_FALSE(cost.Evaluate(params_behind, res, nullptr));
  PoseOnlyReprojectionCost<3> pose_only(m, kK, behind);
  EXPECT_FALSE(pose_only.Evaluate(params, res, nullptr));
  // Plus and Minus are inverse to each other.
  SE3LeftManifold manifold;
  const double delta[6] = {0.01, -0.02, 0.03, 0.002, -0.001, 0.004};
  PoseParams y;
  ASSERT_TRUE(manifold.Plus(x.data(), delta, y.data()));
  double back[6];
  ASSERT_TRUE(manifold.Minus(y.data(), x.data(), back));
  for (int k = 0; k < 6; ++k) EXPECT_NEAR(back[k], delta[k], 1e-10);
}

// A frame observing a synthetic scene with noise and a fraction of wrong matches.
TEST(OptimizePose, RecoversPoseAndFlagsOutliers) {
  const auto calib = testing::TestCalibration();
  const auto scene = testing::RandomScene(400, 8);
  const geometry::SE3 truth = SomePose();
  for (bool with_depth : {true, false}) {
    std::vector<int> point_of;
    Frame f(testing::ObserveScene(scene, truth, calib, 0.5, with_depth, 3, &point_of), 0, 0);
    ASSERT_GT(f.N(), 100u);
    std::mt19937 rng(1);
    std::vector<bool> corrupted(f.N(), false);
    for (size_t i = 0; i < f.N(); ++i) {
      Eigen::Vector3d p = scene.points[point_of[i]];
      if (i % 10 == 0) {
        p += Eigen::Vector3d(0.5, -0.4, 0.3);  // a wrong match
        corrupted[i] = true;
      }
      if (i == 5) {  // a wrong match behind the camera: an outlier that must not steer the solve
        p = truth.Inverse() * Eigen::Vector3d(0.2, 0.1, -4.0);
        corrupted[i] = true;
      }
      f.map_points[i] = std::make_shared<MapPoint>(i, p, 0);
    }
    f.T_cam_world =
        geometry::SE3::Exp((geometry::Vec6() << 0.05, -0.03, 0.04, 0.02, -0.01, 0.015).finished()) *
        truth;
    const int inliers = OptimizePose(f);
    EXPECT_TRUE(f.outlier[5]);
    const geometry::SE3 err = *f.T_cam_world * truth.Inverse();
    EXPECT_LT(err.Translation().norm(), 0.01) << "depth " << with_depth;
    EXPECT_LT(err.Rotation().AngleRad(), 0.002) << "depth " << with_depth;
    int flagged_corrupted = 0, flagged_good = 0;
    for (size_t i = 0; i < f.N(); ++i) {
      if (f.outlier[i]) (corrupted[i] ? flagged_corrupted : flagged_good)++;
    }
    const int num_corrupted =
        static_cast<int>(std::count(corrupted.begin(), corrupted.end(), true));
    EXPECT_GE(flagged_corrupted, num_corrupted - 2);
    EXPECT_LE(flagged_good, static_cast<int>(0.1 * f.N()));
    EXPECT_EQ(inliers, static_cast<int>(f.N()) - flagged_corrupted - flagged_good);
  }
}

TEST(OptimizePose, TooFewMatchesLeavesPoseAlone) {
  const auto calib = testing::TestCalibration();
  const auto scene = testing::RandomScene(50, 2);
  std::vector<int> point_of;
  Frame f(testing::ObserveScene(scene, geometry::SE3(), calib, 0.0, true, 3, &point_of), 0, 0);
  EXPECT_EQ(OptimizePose(f), 0);  // no pose set
  f.T_cam_world = geometry::SE3();
  EXPECT_EQ(OptimizePose(f), 0);  // no matches
}

// Five keyframes along a line with noisy poses (all but the first) and noisy points; depth on every
// other keyframe, so both residual kinds take part.
struct NoisyChain {
  testing::Scene scene = testing::RandomScene(500, 17);
  Map map;
  std::vector<std::shared_ptr<KeyFrame>> kfs;
  std::vector<geometry::SE3> truth;
  std::map<int, std::shared_ptr<MapPoint>> points;

  NoisyChain() {
    const auto calib = testing::TestCalibration();
    std::mt19937 rng(9);
    std::normal_distribution<double> n01(0.0, 1.0);
    for (int k = 0; k < 5; ++k) {
      const geometry::SE3 T_cw(geometry::SO3::Exp(Eigen::Vector3d(0, 0.02 * k, 0)),
                               Eigen::Vector3d(-0.4 * k, 0.01 * k, 0));
      truth.push_back(T_cw);
      std::vector<int> point_of;
      Frame frame(testing::ObserveScene(scene, T_cw, calib, 0.3, k % 2 == 0, 100 + k, &point_of), k,
                  0.1 * k);
      geometry::Vec6 noise;
      for (int d = 0; d < 6; ++d) noise(d) = (d < 3 ? 0.02 : 0.005) * n01(rng);
      frame.T_cam_world = k == 0 ? T_cw : geometry::SE3::Exp(noise) * T_cw;
      auto kf = std::make_shared<KeyFrame>(map.NewKeyFrameId(), frame);
      map.AddKeyFrame(kf);
      for (size_t i = 0; i < point_of.size(); ++i) {
        auto& mp = points[point_of[i]];
        if (!mp) {
          const Eigen::Vector3d noisy =
              scene.points[point_of[i]] + 0.03 * Eigen::Vector3d(n01(rng), n01(rng), n01(rng));
          mp = std::make_shared<MapPoint>(map.NewMapPointId(), noisy, kf->id());
          map.AddMapPoint(mp);
        }
        map.AddObservation(mp, kf, static_cast<int>(i));
      }
      kfs.push_back(kf);
    }
    for (auto& [i, mp] : points) map.UpdateNormalAndDepth(*mp);
    for (const auto& kf : kfs) map.UpdateConnections(kf);
  }
  double PoseError() const {
    double e = 0;
    for (size_t k = 1; k < kfs.size(); ++k) {
      e += (kfs[k]->T_cam_world() * truth[k].Inverse()).Translation().norm();
    }
    return e / static_cast<double>(kfs.size() - 1);
  }
  // Median over the points seen by two or more keyframes (one view leaves a mono point free).
  double PointError() const {
    std::vector<double> e;
    for (const auto& [i, mp] : points) {
      if (mp->bad() || mp->observations().size() < 2) continue;
      e.push_back((mp->position() - scene.points[i]).norm());
    }
    std::nth_element(e.begin(), e.begin() + e.size() / 2, e.end());
    return e[e.size() / 2];
  }
};

// Local BA over a chain of keyframes with noisy poses and points recovers them.
TEST(LocalBundleAdjustment, RecoversPosesAndPointsFromNoisyObservations) {
  NoisyChain w;
  const double pose_before = w.PoseError(), point_before = w.PointError();
  LocalBAOptions options;
  options.iterations = 20;
  const LocalBAStats stats = LocalBundleAdjustment(w.kfs.back(), w.map, nullptr, options);
  EXPECT_TRUE(stats.ran);
  EXPECT_EQ(stats.behind, 0);
  EXPECT_GE(stats.fixed_keyframes, 1);  // the map's first keyframe
  EXPECT_LT(w.PoseError(), 0.2 * pose_before);
  EXPECT_LT(w.PoseError(), 0.005);
  EXPECT_LT(w.PointError(), 0.3 * point_before)
      << "before " << point_before << " erased " << stats.outliers_erased;
  EXPECT_EQ(w.kfs[0]->T_cam_world().Translation().norm(), 0.0);  // fixed
}

// A point that a wrong fusion left behind one of its observers (seen on the rendered loop after a
// loop correction: 30 m behind the keyframe) must not steer the solve: its clamped reprojection
// (~1e11 px) outweighed every other residual and moved that keyframe 7 m. The observation is left
// out of the solve and erased; the rest is solved as without it.
TEST(LocalBundleAdjustment, APointBehindItsKeyFrameIsErasedAndDoesNotSteerTheSolve) {
  NoisyChain w;
  const auto& kf = w.kfs[3];
  std::shared_ptr<MapPoint> moved;
  for (const auto& [i, mp] : w.points) {
    if (mp->observations().size() >= 3 && mp->observations().count(kf->id()) != 0) {
      moved = mp;
      break;
    }
  }
  ASSERT_TRUE(moved);
  Eigen::Vector3d p_cam = kf->T_cam_world() * moved->position();
  p_cam.z() = -5.0;
  moved->set_position(kf->T_world_cam() * p_cam);
  LocalBAOptions options;
  options.iterations = 20;
  const LocalBAStats stats = LocalBundleAdjustment(w.kfs.back(), w.map, nullptr, options);
  EXPECT_TRUE(stats.ran);
  EXPECT_GE(stats.behind, 1);
  EXPECT_EQ(moved->observations().count(kf->id()), 0u);  // erased
  EXPECT_GT(stats.iterations, 1);
  EXPECT_LT(w.PoseError(), 0.005);
}

TEST(LocalBundleAdjustment, AbortFlagStopsEarly) {
  const auto calib = testing::TestCalibration();
  const auto scene = testing::RandomScene(300, 3);
  Map map;
  std::vector<std::shared_ptr<KeyFrame>> kfs;
  std::map<int, std::shared_ptr<MapPoint>> points;
  for (int k = 0; k < 3; ++k) {
    std::vector<int> point_of;
    const geometry::SE3 T(geometry::SO3(), Eigen::Vector3d(-0.3 * k, 0, 0));
    Frame frame(testing::ObserveScene(scene, T, calib, 0.5, true, k, &point_of), k, k);
    // Off by 5 cm: an unaborted BA would move the poses.
    frame.T_cam_world =
        k == 0 ? T : geometry::SE3(geometry::SO3(), Eigen::Vector3d(0.05, 0, 0)) * T;
    auto kf = std::make_shared<KeyFrame>(map.NewKeyFrameId(), frame);
    map.AddKeyFrame(kf);
    for (size_t i = 0; i < point_of.size(); ++i) {
      auto& mp = points[point_of[i]];
      if (!mp) {
        mp = std::make_shared<MapPoint>(map.NewMapPointId(), scene.points[point_of[i]], kf->id());
        map.AddMapPoint(mp);
      }
      map.AddObservation(mp, kf, static_cast<int>(i));
    }
    kfs.push_back(kf);
  }
  for (const auto& kf : kfs) map.UpdateConnections(kf);
  const geometry::SE3 before = kfs[2]->T_cam_world();
  const std::atomic<bool> abort{true};
  const LocalBAStats stats = LocalBundleAdjustment(kfs[2], map, &abort);
  EXPECT_TRUE(stats.ran);
  EXPECT_TRUE(stats.aborted);
  EXPECT_LT((kfs[2]->T_cam_world().Translation() - before.Translation()).norm(), 0.02);
}

// Adds a keyframe at T_true (its estimate T_est) observing `scene`; the scene's points become map
// points on first sight.
std::shared_ptr<KeyFrame> AddObservingKeyFrame(Map& map, const testing::Scene& scene,
                                               const std::shared_ptr<const Calibration>& calib,
                                               const geometry::SE3& T_true,
                                               const geometry::SE3& T_est, uint32_t seed,
                                               std::map<int, std::shared_ptr<MapPoint>>* points) {
  std::vector<int> point_of;
  Frame frame(testing::ObserveScene(scene, T_true, calib, 0.5, true, seed, &point_of), seed, seed);
  frame.T_cam_world = T_est;
  auto kf = std::make_shared<KeyFrame>(map.NewKeyFrameId(), frame);
  map.AddKeyFrame(kf);
  for (size_t i = 0; i < point_of.size(); ++i) {
    auto& mp = (*points)[point_of[i]];
    if (!mp) {
      mp = std::make_shared<MapPoint>(map.NewMapPointId(), scene.points[point_of[i]], kf->id());
      map.AddMapPoint(mp);
    }
    map.AddObservation(mp, kf, static_cast<int>(i));
  }
  return kf;
}

// A camera turning in place: every keyframe sees every point, so ORB-SLAM's window (the keyframe
// and all its covisibles) grows with the map. The bounded window must stay the same size, and so
// must the solve (observations), however many keyframes the map holds.
TEST(LocalBundleAdjustment, WindowStaysBoundedWhenEveryKeyFrameSeesEveryOther) {
  const auto calib = testing::TestCalibration();
  const auto scene = testing::RandomScene(400, 5);
  LocalBAOptions bounded;
  bounded.max_keyframes = bounded.max_fixed_keyframes = 20;
  LocalBAOptions unbounded;
  unbounded.max_keyframes = unbounded.max_fixed_keyframes = 1000;
  std::vector<double> bounded_obs, unbounded_obs;
  for (int num_kfs : {10, 40, 80}) {
    Map map;
    std::map<int, std::shared_ptr<MapPoint>> points;
    std::shared_ptr<KeyFrame> last;
    for (int k = 0; k < num_kfs; ++k) {
      const geometry::SE3 T(geometry::SO3::Exp(Eigen::Vector3d(0, 0.002 * k, 0.001 * k)),
                            Eigen::Vector3d::Zero());
      last = AddObservingKeyFrame(map, scene, calib, T, T, 300 + k, &points);
    }
    for (const auto& kf : map.KeyFrames()) map.UpdateConnections(kf);
    LocalBAStats b, u;
    ASSERT_NE(LocalBAJob::Build(last, map, bounded, &b), nullptr);
    ASSERT_NE(LocalBAJob::Build(last, map, unbounded, &u), nullptr);
    EXPECT_LE(b.keyframes, bounded.max_keyframes);
    EXPECT_LE(b.fixed_keyframes, bounded.max_fixed_keyframes);
    EXPECT_EQ(u.keyframes, num_kfs);  // ORB-SLAM's window: all of them
    EXPECT_LE(b.observations, b.points * (bounded.max_keyframes + bounded.max_fixed_keyframes));
    bounded_obs.push_back(b.observations);
    unbounded_obs.push_back(u.observations);
    if (num_kfs > 40) {
      EXPECT_GT(b.fixed_dropped, 0);
    }
  }
  // From 40 keyframes on the bound holds the problem size; unbounded it doubles with the map.
  EXPECT_LT(bounded_obs[2], 1.05 * bounded_obs[1]);
  EXPECT_GT(unbounded_obs[2], 1.8 * unbounded_obs[1]);
}

// Build / Solve / Apply in separate steps (the staged mode's order) give the same map as the
// one-call local BA.
TEST(LocalBundleAdjustment, StagedStepsMatchTheOneCallSolve) {
  const auto calib = testing::TestCalibration();
  const auto scene = testing::RandomScene(300, 11);
  auto make = [&](Map& map) {
    std::map<int, std::shared_ptr<MapPoint>> points;
    std::shared_ptr<KeyFrame> last;
    for (int k = 0; k < 4; ++k) {
      const geometry::SE3 T(geometry::SO3(), Eigen::Vector3d(-0.3 * k, 0, 0));
      const geometry::SE3 offset(geometry::SO3(), Eigen::Vector3d(0.02, -0.01, 0));
      last = AddObservingKeyFrame(map, scene, calib, T, k == 0 ? T : offset * T, 40 + k, &points);
    }
    for (const auto& kf : map.KeyFrames()) map.UpdateConnections(kf);
    return last;
  };
  Map a, b;
  const auto kf_a = make(a), kf_b = make(b);
  const LocalBAStats sa = LocalBundleAdjustment(kf_a, a, nullptr);
  auto job = LocalBAJob::Build(kf_b, b, LocalBAOptions{}, nullptr);
  ASSERT_NE(job, nullptr);
  const geometry::SE3 before = kf_b->T_cam_world();
  job->Solve(nullptr);
  EXPECT_EQ(kf_b->T_cam_world().Matrix(), before.Matrix());  // nothing written before Apply
  const LocalBAStats sb = job->Apply(b);
  EXPECT_TRUE(sb.ran);
  EXPECT_EQ(sa.observations, sb.observations);
  EXPECT_EQ(sa.outliers_erased, sb.outliers_erased);
  EXPECT_EQ(kf_a->T_cam_world().Matrix(), kf_b->T_cam_world().Matrix());
  EXPECT_GT((kf_b->T_cam_world().Translation() - before.Translation()).norm(), 0.005);
}

}  // namespace
}  // namespace hsdslam::sparse
