#include "sparse/map.h"

#include <gtest/gtest.h>

#include "sparse/test_scene.h"

namespace hsdslam::sparse {
namespace {

struct TestMap {
  Map map;
  testing::Scene scene;
  std::vector<std::shared_ptr<KeyFrame>> kfs;
  std::vector<std::vector<int>> point_of;           // per keyframe
  std::map<int, std::shared_ptr<MapPoint>> points;  // scene index -> point
};

// Keyframes along x; each sees the scene points in its view, all with depth.
void Build(TestMap* t, int num_kfs, double step, size_t num_points = 600) {
  const auto calib = testing::TestCalibration();
  t->scene = testing::RandomScene(num_points, 5);
  for (int k = 0; k < num_kfs; ++k) {
    const geometry::SE3 T_cw(geometry::SO3(), Eigen::Vector3d(-step * k, 0, 0));
    std::vector<int> point_of;
    Frame frame(testing::ObserveScene(t->scene, T_cw, calib, 0.0, true, k, &point_of), k, 0.1 * k);
    frame.T_cam_world = T_cw;
    auto kf = std::make_shared<KeyFrame>(t->map.NewKeyFrameId(), frame);
    t->map.AddKeyFrame(kf);
    for (size_t i = 0; i < point_of.size(); ++i) {
      auto& mp = t->points[point_of[i]];
      if (!mp) {
        mp = std::make_shared<MapPoint>(t->map.NewMapPointId(), t->scene.points[point_of[i]],
                                        kf->id());
        t->map.AddMapPoint(mp);
      }
      t->map.AddObservation(mp, kf, static_cast<int>(i));
    }
    t->kfs.push_back(kf);
    t->point_of.push_back(point_of);
  }
  for (auto& [i, mp] : t->points) {
    t->map.UpdateNormalAndDepth(*mp);
    t->map.ComputeDistinctiveDescriptor(*mp);
  }
  for (const auto& kf : t->kfs) t->map.UpdateConnections(kf);
}

TEST(Map, PosesAreStoredWorldToCameraAndExposedCameraToWorld) {
  TestMap t;
  Build(&t, 2, 0.5);
  const auto& kf = t.kfs[1];
  EXPECT_NEAR(kf->CameraCenter().x(), 0.5, 1e-12);
  EXPECT_NEAR(kf->T_world_cam().Translation().x(), 0.5, 1e-12);
  EXPECT_NEAR(kf->T_cam_world().Translation().x(), -0.5, 1e-12);
}

TEST(Map, RgbdObservationsCountTwice) {
  TestMap t;
  Build(&t, 1, 0.0);
  const auto& f = t.kfs[0]->features();
  int stereo = 0;
  for (const auto& [i, mp] : t.points) {
    // uR = u - bf/d < 0 (near the left border) makes an observation monocular, as in ORB-SLAM.
    const int idx = mp->observations().begin()->second;
    const bool has_ur = f.u_right[idx] >= 0;
    stereo += has_ur ? 1 : 0;
    EXPECT_EQ(mp->NumObservations(), has_ur ? 2 : 1);
    EXPECT_EQ(mp->observations().size(), 1u);
  }
  EXPECT_GT(stereo, static_cast<int>(0.9 * t.points.size()));
}

TEST(Map, CovisibilityWeightsAndSpanningTree) {
  TestMap t;
  Build(&t, 4, 0.4);
  for (size_t a = 0; a < t.kfs.size(); ++a) {
    for (size_t b = 0; b < t.kfs.size(); ++b) {
      if (a == b) continue;
      int shared = 0;
      for (const auto& mp : t.kfs[a]->map_points()) {
        if (mp && mp->IndexIn(t.kfs[b]->id())) ++shared;
      }
      if (shared >= kCovisibilityThreshold) {
        EXPECT_EQ(t.kfs[a]->Weight(t.kfs[b]->id()), shared) << a << " " << b;
      } else {
        EXPECT_EQ(t.kfs[a]->Weight(t.kfs[b]->id()), 0);
      }
    }
  }
  // Neighbours come sorted by weight; the parent is the strongest link at creation time.
  const auto cov = t.kfs[1]->Covisibles();
  ASSERT_GE(cov.size(), 2u);
  for (size_t i = 1; i < cov.size(); ++i) {
    EXPECT_GE(t.kfs[1]->Weight(cov[i - 1]->id()), t.kfs[1]->Weight(cov[i]->id()));
  }
  EXPECT_EQ(t.kfs[0]->parent(), nullptr);
  EXPECT_EQ(t.kfs[1]->parent(), t.kfs[0]);
  ASSERT_NE(t.kfs[3]->parent(), nullptr);
  EXPECT_EQ(t.kfs[0]->children().size() + t.kfs[1]->children().size() + t.kfs[2]->children().size(),
            3u);
}

TEST(Map, EraseObservationMakesPointBadBelowThreeObservations) {
  TestMap t;
  Build(&t, 2, 0.2);
  std::shared_ptr<MapPoint> shared;
  for (const auto& [i, mp] : t.points) {
    if (mp->observations().size() == 2) {
      shared = mp;
      break;
    }
  }
  ASSERT_TRUE(shared);
  EXPECT_EQ(shared->NumObservations(), 4);
  const int idx1 = *shared->IndexIn(t.kfs[1]->id());
  t.map.EraseObservation(shared, t.kfs[1]->id());
  EXPECT_EQ(t.kfs[1]->map_point(idx1), nullptr);
  // Two (one RGB-D observation) left: the point is culled.
  EXPECT_TRUE(shared->bad());
  const auto remaining = t.map.MapPoints();
  EXPECT_EQ(remaining.end(), std::find(remaining.begin(), remaining.end(), shared));
}

TEST(Map, ReplaceMovesObservations) {
  TestMap t;
  Build(&t, 2, 0.2);
  // A duplicate of a point seen only by keyframe 0, observed by keyframe 1 at the same keypoint.
  std::shared_ptr<MapPoint> a;
  for (const auto& [i, mp] : t.points) {
    if (mp->observations().size() == 2) {
      a = mp;
      break;
    }
  }
  ASSERT_TRUE(a);
  const int idx1 = *a->IndexIn(t.kfs[1]->id());
  t.map.EraseObservation(a, t.kfs[1]->id());  // makes `a` bad: restore a fresh pair instead
  auto p = std::make_shared<MapPoint>(t.map.NewMapPointId(), a->position(), t.kfs[0]->id());
  auto q = std::make_shared<MapPoint>(t.map.NewMapPointId(), a->position(), t.kfs[1]->id());
  t.map.AddMapPoint(p);
  t.map.AddMapPoint(q);
  if (auto m = t.kfs[0]->map_point(0)) t.map.SetBad(m);
  t.map.AddObservation(p, t.kfs[0], 0);
  t.map.AddObservation(q, t.kfs[1], idx1);
  t.map.Replace(q, p);
  EXPECT_TRUE(q->bad());
  EXPECT_EQ(q->replaced_by(), p);
  EXPECT_EQ(t.kfs[1]->map_point(idx1), p);
  EXPECT_EQ(p->observations().size(), 2u);
  EXPECT_EQ(p->NumObservations(), 4);
}

TEST(Map, CulledKeyFrameKeepsFramePosesResolvable) {
  TestMap t;
  Build(&t, 4, 0.3);
  const auto victim = t.kfs[2];
  // A frame tracked against the victim, 5 cm ahead of it.
  const geometry::SE3 T_cam_ref(geometry::SO3(), Eigen::Vector3d(0, 0, -0.05));
  const geometry::SE3 expected = (T_cam_ref * victim->T_cam_world()).Inverse();
  auto children = victim->children();
  t.map.SetBad(victim);
  EXPECT_TRUE(victim->bad());
  EXPECT_EQ(t.map.GetKeyFrame(victim->id()), nullptr);
  EXPECT_EQ(t.map.NumKeyFrames(), 3u);
  for (const auto& c : children) {
    ASSERT_NE(c->parent(), nullptr);
    EXPECT_FALSE(c->parent()->bad());
  }
  for (const auto& mp : t.map.MapPoints()) EXPECT_FALSE(mp->IndexIn(victim->id()).has_value());
  const auto got = t.map.ResolveRelativePose(victim->id(), T_cam_ref);
  ASSERT_TRUE(got.has_value());
  EXPECT_NEAR((got->Translation() - expected.Translation()).norm(), 0.0, 1e-9);
  // The first keyframe is never culled.
  t.map.SetBad(t.kfs[0]);
  EXPECT_FALSE(t.kfs[0]->bad());
}

TEST(Map, DistinctiveDescriptorIsTheMedoid) {
  Map map;
  const auto calib = testing::TestCalibration();
  auto scene = testing::RandomScene(1, 3);
  scene.points[0] = Eigen::Vector3d(0.1, 0.2, 3.0);  // in view
  std::vector<std::shared_ptr<KeyFrame>> kfs;
  auto mp = std::make_shared<MapPoint>(0, scene.points[0], 0);
  map.AddMapPoint(mp);
  // Three views: two identical descriptors and one far from both.
  for (int k = 0; k < 3; ++k) {
    std::vector<int> point_of;
    auto f = testing::ObserveScene(scene, geometry::SE3(), calib, 0, true, k, &point_of);
    ASSERT_EQ(f->N(), 1u);
    if (k == 2) f->descriptors.setTo(cv::Scalar(0xFF));
    if (k < 2) f->descriptors.setTo(cv::Scalar(0x0F));
    Frame frame(f, k, k);
    frame.T_cam_world = geometry::SE3();
    auto kf = std::make_shared<KeyFrame>(map.NewKeyFrameId(), frame);
    map.AddKeyFrame(kf);
    map.AddObservation(mp, kf, 0);
  }
  map.ComputeDistinctiveDescriptor(*mp);
  EXPECT_EQ(mp->descriptor().at<uint8_t>(0, 0), 0x0F);
}

}  // namespace
}  // namespace hsdslam::sparse
