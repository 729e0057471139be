#include "sparse/loop_closing.h"

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <map>
#include <memory>
#include <thread>
#include <vector>

#include "sparse/global_ba.h"
#include "sparse/sparse_slam.h"
#include "sparse/test_scene.h"

namespace hsdslam::sparse {
namespace {

using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;
using geometry::Vec6;

constexpr int kLap = 24;  // keyframes per lap (15 degrees apart)

// Camera k on a circle of radius 4 m, looking outwards at a wall of points 10 m from the centre.
SE3 TrueWorldCam(int k) {
  const double a = 2.0 * M_PI * k / kLap;
  geometry::Mat3 R;
  R.col(0) = Vec3(std::sin(a), 0, -std::cos(a));
  R.col(1) = Vec3(0, 1, 0);
  R.col(2) = Vec3(std::cos(a), 0, std::sin(a));
  return SE3(SO3(R), Vec3(4 * std::cos(a), 0, 4 * std::sin(a)));
}

testing::Scene Wall(size_t n) {
  testing::Scene s = testing::RandomScene(n, 11);
  std::mt19937 rng(12);
  std::uniform_real_distribution<double> angle(0, 2 * M_PI), height(-2, 2);
  for (auto& p : s.points) {
    const double a = angle(rng);
    p = Vec3(10 * std::cos(a), height(rng), 10 * std::sin(a));
  }
  return s;
}

// A map as a drifting tracker builds it: a lap and a bit of a circle, each keyframe re-using the
// points of the last two keyframes and creating the others anew at its own (drifted) pose, so the
// revisit duplicates the first keyframes' points and the loop is not yet closed.
struct LoopWorld {
  Map map;
  KeyFrameDatabase database;
  testing::Scene scene = Wall(2500);
  std::vector<std::shared_ptr<KeyFrame>> kfs;
  std::vector<SE3> truth;                                           // T_world_cam
  std::map<int, std::pair<int, std::shared_ptr<MapPoint>>> latest;  // scene -> (creator, point)

  void AddKeyFrame(const SE3& T_world_cam_est, const SE3& T_world_cam_true) {
    const int k = static_cast<int>(kfs.size());
    std::vector<int> point_of;
    auto features = testing::ObserveScene(scene, T_world_cam_true.Inverse(),
                                          testing::TestCalibration(), 0.0, true, k, &point_of);
    Frame frame(features, k, 0.1 * k);
    frame.T_cam_world = T_world_cam_est.Inverse();
    auto kf = std::make_shared<KeyFrame>(map.NewKeyFrameId(), frame);
    map.AddKeyFrame(kf);
    for (size_t i = 0; i < point_of.size(); ++i) {
      auto it = latest.find(point_of[i]);
      std::shared_ptr<MapPoint> mp;
      if (it != latest.end() && k - it->second.first <= 2) {
        mp = it->second.second;
      } else {
        const Vec3 p_cam = T_world_cam_true.Inverse() * scene.points[point_of[i]];
        mp = std::make_shared<MapPoint>(map.NewMapPointId(), T_world_cam_est * p_cam, kf->id());
        map.AddMapPoint(mp);
        latest[point_of[i]] = {k, mp};
      }
      map.AddObservation(mp, kf, static_cast<int>(i));
    }
    for (const auto& mp : kf->map_points()) {
      if (!mp) continue;
      map.UpdateNormalAndDepth(*mp);
      map.ComputeDistinctiveDescriptor(*mp);
    }
    map.UpdateConnections(kf);
    database.Add(kf->id(), kf->features().bow);
    kfs.push_back(kf);
    truth.push_back(T_world_cam_true);
  }

  explicit LoopWorld(int num_kfs) {
    SE3 est = TrueWorldCam(0);
    Vec6 bias;
    bias << 0.003, 0.008, 0.01, 0.0, 0.001, 0.0;  // per step: [rho; omega] in the camera
    for (int k = 0; k < num_kfs; ++k) {
      if (k > 0) est = est * SE3::Exp(bias) * (TrueWorldCam(k - 1).Inverse() * TrueWorldCam(k));
      AddKeyFrame(est, TrueWorldCam(k));
    }
  }

  double PositionRmse() const {
    double s = 0;
    for (size_t k = 0; k < kfs.size(); ++k) {
      s += (kfs[k]->CameraCenter() - truth[k].Translation()).squaredNorm();
    }
    return std::sqrt(s / kfs.size());
  }
};

LoopClosingOptions TestOptions() {
  LoopClosingOptions o;
  o.min_keyframe_gap = 10;
  o.global_ba = false;
  return o;
}

// Everything a correction would touch.
struct MapState {
  std::map<uint64_t, Vec6> poses;
  std::map<uint64_t, Vec3> points;
  std::map<uint64_t, std::map<uint64_t, int>> observations, weights;

  explicit MapState(const Map& map) {
    for (const auto& kf : map.KeyFrames()) {
      poses[kf->id()] = kf->T_cam_world().Log();
      weights[kf->id()] = kf->connection_weights();
    }
    for (const auto& mp : map.MapPoints()) {
      points[mp->id()] = mp->position();
      observations[mp->id()] = mp->observations();
    }
  }
  bool operator==(const MapState& o) const {
    return poses == o.poses && points == o.points && observations == o.observations &&
           weights == o.weights;
  }
};

TEST(LoopClosing, OptionsAreChecked) {
  LoopClosingOptions o;
  EXPECT_NO_THROW(o.Check());
  o.min_coincidences = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = LoopClosingOptions{};
  o.ransac_min_inliers = 2;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = LoopClosingOptions{};
  o.max_drift_fraction = -1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  SparseSlamOptions so;
  so.loops.min_final_matches = 0;
  EXPECT_THROW(so.Check(), std::invalid_argument);
}

TEST(LoopClosing, RejectedCandidatesNeverChangeTheMap) {
  LoopWorld world(kLap);  // one lap, stopped short of the revisit
  LoopClosing closer(TestOptions(), world.map, world.database);
  for (int k = 12; k < kLap - 2; ++k) {
    const MapState before(world.map);
    EXPECT_FALSE(closer.ProcessKeyFrame(world.kfs[k])) << k;
    EXPECT_TRUE(MapState(world.map) == before) << "keyframe " << k << " changed the map";
  }
  const LoopClosingStats stats = closer.Stats();
  EXPECT_GT(stats.candidates_verified, 0u);  // candidates were found, and all were rejected
  EXPECT_EQ(stats.candidates_rejected, stats.candidates_verified);
  EXPECT_EQ(stats.loops, 0u);
  EXPECT_TRUE(closer.Loops().empty());
}

TEST(LoopClosing, ClosesTheLoopAndTheEventCarriesTheBeforeAndAfterPoses) {
  LoopWorld world(kLap + 6);
  const double rmse_before = world.PositionRmse();
  std::vector<SE3> poses_before;
  for (const auto& kf : world.kfs) poses_before.push_back(kf->T_world_cam());
  LoopClosing closer(TestOptions(), world.map, world.database);
  std::vector<LoopEvent> events;
  closer.SetLoopObserver([&](const LoopEvent& e) { events.push_back(e); });
  int closed_at = -1;
  for (int k = 12; k < kLap + 6 && closed_at < 0; ++k) {
    if (closer.ProcessKeyFrame(world.kfs[k])) closed_at = k;
  }
  // Keyframes 22 and 23 already see part of keyframe 0's view.
  ASSERT_GE(closed_at, kLap - 2) << "no loop closed";
  EXPECT_LE(closed_at, kLap + 2);
  ASSERT_EQ(events.size(), 1u);
  const LoopEvent& e = events[0];
  EXPECT_EQ(e.stage, LoopEvent::Stage::kEssentialGraph);
  EXPECT_EQ(e.keyframe_id, world.kfs[closed_at]->id());
  EXPECT_EQ(e.frame_index, static_cast<size_t>(closed_at));
  EXPECT_LE(e.matched_keyframe_id, 4u);
  // P_kf: exactly the pose the keyframe had; P_kf_hat: where it truly is.
  EXPECT_LT((e.T_world_kf_before.Translation() - poses_before[closed_at].Translation()).norm(),
            1e-12);
  EXPECT_LT(
      (e.T_world_kf_before.Rotation().Inverse() * poses_before[closed_at].Rotation()).Log().norm(),
      1e-12);
  const double drift =
      (poses_before[closed_at].Translation() - world.truth[closed_at].Translation()).norm();
  EXPECT_GT(drift, 0.15);
  EXPECT_LT((e.T_world_kf_after.Translation() - world.truth[closed_at].Translation()).norm(), 0.03);
  EXPECT_LT(
      (e.T_world_kf_after.Rotation().Inverse() * world.truth[closed_at].Rotation()).Log().norm(),
      0.002);
  // The corrected poses of every keyframe, as the map now has them.
  ASSERT_EQ(e.keyframe_T_world_cam.size(), world.map.NumKeyFrames());
  for (const auto& kf : world.kfs) {
    EXPECT_LT((e.keyframe_T_world_cam.at(kf->id()).Translation() - kf->CameraCenter()).norm(),
              1e-12);
  }
  EXPECT_LT(world.PositionRmse(), 0.5 * rmse_before)
      << "before " << rmse_before << " after " << world.PositionRmse();
  const auto loops = closer.Loops();
  ASSERT_EQ(loops.size(), 1u);
  EXPECT_NEAR(loops[0].correction_m,
              (e.T_world_kf_after.Translation() - e.T_world_kf_before.Translation()).norm(), 1e-9);
  EXPECT_GE(loops[0].matches, TestOptions().min_final_matches);
}

// The schedule of detection beside local mapping's BA: each keyframe detected on BeginKeyFrame,
// corrected only after its InsertKeyFrame. It closes the same loop as ProcessKeyFrame, with the
// same poses, and writes nothing before the hand-over.
TEST(LoopClosing, DetectionAheadOfTheHandOverClosesTheSameLoopAfterIt) {
  LoopWorld reference(kLap + 6), world(kLap + 6);
  LoopClosing reference_closer(TestOptions(), reference.map, reference.database);
  int reference_closed = -1;
  for (int k = 12; k < kLap + 6 && reference_closed < 0; ++k) {
    if (reference_closer.ProcessKeyFrame(reference.kfs[k])) reference_closed = k;
  }
  ASSERT_GE(reference_closed, 0);

  LoopClosing closer(TestOptions(), world.map, world.database);
  int closed_at = -1;
  for (int k = 12; k <= reference_closed; ++k) {
    const MapState before(world.map);
    closer.BeginKeyFrame(world.kfs[k]);
    closer.WaitForDetection();
    // What a local BA would still be solving for: the correction has not started.
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    EXPECT_TRUE(MapState(world.map) == before) << "keyframe " << k << " changed the map early";
    closer.InsertKeyFrame(world.kfs[k]);
    closer.WaitUntilIdle();
    if (closer.Stats().loops > 0 && closed_at < 0) closed_at = k;
  }
  EXPECT_EQ(closed_at, reference_closed);
  ASSERT_EQ(closer.Loops().size(), 1u);
  for (size_t i = 0; i < world.kfs.size(); ++i) {
    EXPECT_LT((world.kfs[i]->CameraCenter() - reference.kfs[i]->CameraCenter()).norm(), 1e-12)
        << "keyframe " << i;
  }
}

TEST(LoopClosing, ACorrectionBeyondPlausibleDriftIsRejectedWithoutTouchingTheMap) {
  LoopWorld world(kLap + 6);
  LoopClosingOptions o = TestOptions();
  // The drift of this world (~0.2 m over the lap) exceeds these bounds, as aliasing would.
  o.max_drift_fraction = 0.0;
  o.max_drift_slack_m = 0.01;
  LoopClosing closer(o, world.map, world.database);
  for (int k = 12; k < kLap + 6; ++k) {
    const MapState before(world.map);
    EXPECT_FALSE(closer.ProcessKeyFrame(world.kfs[k])) << k;
    EXPECT_TRUE(MapState(world.map) == before) << "keyframe " << k << " changed the map";
  }
  EXPECT_GT(closer.Stats().rejected_implausible, 0u);
  EXPECT_EQ(closer.Stats().loops, 0u);
}

TEST(LoopClosing, ThreadedRunMergesTheGlobalBAAndSendsASecondEvent) {
  LoopWorld world(kLap + 6);
  LoopClosingOptions o = TestOptions();
  o.global_ba = true;
  LoopClosing closer(o, world.map, world.database);
  std::vector<LoopEvent> events;
  std::mutex m;
  closer.SetLoopObserver([&](const LoopEvent& e) {
    std::lock_guard<std::mutex> lock(m);
    events.push_back(e);
  });
  for (int k = 12; k < kLap + 6; ++k) closer.InsertKeyFrame(world.kfs[k]);
  closer.WaitUntilIdle();
  ASSERT_TRUE(closer.PendingGlobalBAFrame().has_value());
  closer.MergeGlobalBA();  // deterministic mode: merged here, not by the BA thread
  EXPECT_FALSE(closer.PendingGlobalBAFrame().has_value());
  std::lock_guard<std::mutex> lock(m);
  // The first correction fuses the revisit's first keyframes only; the keyframes after them still
  // hold duplicates and may close the loop once more (aborting the first global BA).
  const auto loops = closer.Loops();
  ASSERT_GE(loops.size(), 1u);
  ASSERT_EQ(events.size(), loops.size() + 1);
  for (size_t i = 0; i < loops.size(); ++i) {
    EXPECT_EQ(events[i].stage, LoopEvent::Stage::kEssentialGraph);
    EXPECT_EQ(events[i].loop_index, i);
    EXPECT_EQ(loops[i].global_ba_merged, i + 1 == loops.size());
    EXPECT_LE(events[i].matched_keyframe_id, 5u);
  }
  EXPECT_EQ(events.back().stage, LoopEvent::Stage::kGlobalBA);
  EXPECT_EQ(events.back().keyframe_id, events[loops.size() - 1].keyframe_id);
  EXPECT_GE(loops.back().global_ba_ms, 0.0);
  EXPECT_EQ(closer.Stats().global_ba_merged, 1u);
  EXPECT_LT(world.PositionRmse(), 0.05);
}

TEST(GlobalBA, KeepsKeyFramesAndPointsAddedWhileItRan) {
  LoopWorld world(kLap - 4);
  std::lock_guard<std::mutex> lock(world.map.mutex());
  // Perturb the map so that the BA has work to do.
  for (size_t k = 1; k < world.kfs.size(); ++k) {
    Vec6 d;
    d << 0.01 * std::sin(k), 0.01 * std::cos(k), 0.005, 0.002, -0.001 * k / 10.0, 0.001;
    world.kfs[k]->SetPose(SE3::Exp(d) * world.kfs[k]->T_cam_world());
  }
  const MapSnapshot snapshot = SnapshotMap(world.map);
  const GlobalBAResult result = GlobalBundleAdjustment(snapshot, 10, nullptr);
  EXPECT_LT(result.final_cost, result.initial_cost);
  EXPECT_FALSE(result.aborted);
  // Meanwhile tracking went on: a new keyframe with new points.
  const auto last = world.kfs.back();
  world.AddKeyFrame(
      world.kfs.back()->T_world_cam() * (world.truth.back().Inverse() * TrueWorldCam(kLap - 4)),
      TrueWorldCam(kLap - 4));
  const auto added = world.kfs.back();
  ASSERT_EQ(added->parent(), last);
  const SE3 T_added_last = added->T_cam_world() * last->T_world_cam();
  std::vector<std::pair<std::shared_ptr<MapPoint>, Vec3>> new_points;  // point, in added's camera
  for (const auto& mp : added->map_points()) {
    if (mp && mp->reference_kf_id() == added->id()) {
      new_points.emplace_back(mp, added->T_cam_world() * mp->position());
    }
  }
  ASSERT_GT(new_points.size(), 10u);
  const size_t num_kfs = world.map.NumKeyFrames(), num_points = world.map.NumMapPoints();
  const SE3 last_before = last->T_cam_world();

  const GlobalBAMergeStats stats = MergeGlobalBAResult(result, world.map);
  EXPECT_EQ(world.map.NumKeyFrames(), num_kfs);
  EXPECT_EQ(world.map.NumMapPoints(), num_points);
  EXPECT_EQ(stats.keyframes_propagated, 1u);
  EXPECT_EQ(stats.keyframes_unreached, 0u);
  EXPECT_GE(stats.points_propagated, new_points.size());
  EXPECT_FALSE(added->bad());
  // The BA moved the old keyframe; the new one kept its pose relative to its parent, its points
  // their place in its camera.
  EXPECT_GT((last->T_cam_world().Inverse() * last_before).Log().norm(), 1e-4);
  EXPECT_LT((added->T_cam_world() * last->T_world_cam() * T_added_last.Inverse()).Log().norm(),
            1e-9);
  for (const auto& [mp, p_cam] : new_points) {
    EXPECT_LT((added->T_cam_world() * mp->position() - p_cam).norm(), 1e-9);
  }
}

}  // namespace
}  // namespace hsdslam::sparse
