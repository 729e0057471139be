#include "sparse/matcher.h"

#include <gtest/gtest.h>

#include "sparse/test_scene.h"

namespace hsdslam::sparse {
namespace {

TEST(Matcher, RotationBins) {
  EXPECT_EQ(RotationBin(0.0), 0);
  EXPECT_EQ(RotationBin(11.9), 0);
  EXPECT_EQ(RotationBin(12.1), 1);
  EXPECT_EQ(RotationBin(359.9), 29);
  EXPECT_EQ(RotationBin(-12.5), 28);
  EXPECT_EQ(RotationBin(720.0 + 13.0), 1);
}

TEST(Matcher, ThreeLargestBinsDropsSmallOnes) {
  std::vector<std::vector<int>> h(kHistogramBins);
  h[3].assign(20, 0);
  h[7].assign(8, 0);
  h[9].assign(1, 0);  // < 10% of 20
  auto best = ThreeLargestBins(h);
  EXPECT_EQ(best[0], 3);
  EXPECT_EQ(best[1], 7);
  EXPECT_EQ(best[2], -1);
  h[9].assign(5, 0);
  best = ThreeLargestBins(h);
  EXPECT_EQ(best[2], 9);
}

// Two views of one scene: keyframe 0 at the origin with map points, frame 1 moved.
struct TwoViews {
  Map map;
  testing::Scene scene;
  std::shared_ptr<KeyFrame> kf;
  Frame last, current;
  std::vector<int> point_of_kf, point_of_cur;
  geometry::SE3 T_cw1;
};

void BuildTwoViews(TwoViews* t, bool with_points = true) {
  const auto calib = testing::TestCalibration();
  t->scene = testing::RandomScene(800, 21);
  const geometry::SE3 T_cw0;
  t->T_cw1 = geometry::SE3(geometry::SO3::Exp(Eigen::Vector3d(0.01, -0.03, 0.02)),
                           Eigen::Vector3d(-0.1, 0.02, -0.05));
  t->last =
      Frame(testing::ObserveScene(t->scene, T_cw0, calib, 0.3, true, 1, &t->point_of_kf), 0, 0.0);
  t->last.T_cam_world = T_cw0;
  t->kf = std::make_shared<KeyFrame>(t->map.NewKeyFrameId(), t->last);
  t->map.AddKeyFrame(t->kf);
  if (with_points) {
    for (size_t i = 0; i < t->last.N(); ++i) {
      auto mp = std::make_shared<MapPoint>(t->map.NewMapPointId(),
                                           t->scene.points[t->point_of_kf[i]], t->kf->id());
      t->map.AddMapPoint(mp);
      t->map.AddObservation(mp, t->kf, static_cast<int>(i));
      t->map.UpdateNormalAndDepth(*mp);
      t->map.ComputeDistinctiveDescriptor(*mp);
      t->last.map_points[i] = mp;
    }
  }
  t->current = Frame(
      testing::ObserveScene(t->scene, t->T_cw1, calib, 0.3, true, 2, &t->point_of_cur), 1, 0.1);
}

// Fraction of matches whose point is the scene point of the keypoint, and their count.
std::pair<int, int> CountMatches(const std::vector<std::shared_ptr<MapPoint>>& matches,
                                 const std::vector<int>& point_of, const testing::Scene& scene) {
  int n = 0, correct = 0;
  for (size_t i = 0; i < matches.size(); ++i) {
    if (!matches[i]) continue;
    ++n;
    if ((matches[i]->position() - scene.points[point_of[i]]).norm() < 1e-9) ++correct;
  }
  return {n, correct};
}

TEST(Matcher, SearchByProjectionMotionModel) {
  TwoViews t;
  BuildTwoViews(&t);
  t.current.T_cam_world = t.T_cw1;
  const Matcher matcher(0.9, true);
  const int n = matcher.SearchByProjection(t.current, t.last, 15);
  const auto [count, correct] = CountMatches(t.current.map_points, t.point_of_cur, t.scene);
  EXPECT_EQ(n, count);
  EXPECT_EQ(correct, count);
  EXPECT_GT(count, 0.8 * static_cast<double>(t.current.N()));
}

TEST(Matcher, SearchByProjectionFailsWithAWrongPose) {
  TwoViews t;
  BuildTwoViews(&t);
  // 20 degrees off: projections land far outside the search windows.
  t.current.T_cam_world =
      geometry::SE3(geometry::SO3::Exp(Eigen::Vector3d(0, 0.35, 0)), Eigen::Vector3d::Zero()) *
      t.T_cw1;
  const Matcher matcher(0.9, true);
  EXPECT_LT(matcher.SearchByProjection(t.current, t.last, 15), 20);
}

TEST(Matcher, SearchByBoW) {
  TwoViews t;
  BuildTwoViews(&t);
  const Matcher matcher(0.7, true);
  std::vector<std::shared_ptr<MapPoint>> matches;
  const int n = matcher.SearchByBoW(*t.kf, t.current, &matches);
  const auto [count, correct] = CountMatches(matches, t.point_of_cur, t.scene);
  EXPECT_EQ(n, count);
  EXPECT_EQ(correct, count);
  EXPECT_GT(count, 0.8 * static_cast<double>(t.current.N()));
}

TEST(Matcher, SearchByProjectionLocalMap) {
  TwoViews t;
  BuildTwoViews(&t);
  const Calibration& c = t.current.calib();
  std::vector<ProjectionCandidate> cands;
  for (const auto& mp : t.last.map_points) {
    const Eigen::Vector3d p = t.T_cw1 * mp->position();
    const Eigen::Vector2d uv = c.Project(p);
    if (!c.InImage(uv.x(), uv.y())) continue;
    cands.push_back({mp, uv.x(), uv.y(), uv.x() - c.bf / p.z(), 0, 1.0});
  }
  const Matcher matcher(0.8, false);
  matcher.SearchByProjection(t.current, cands, 3);
  const auto [count, correct] = CountMatches(t.current.map_points, t.point_of_cur, t.scene);
  EXPECT_EQ(correct, count);
  EXPECT_GT(count, 0.8 * static_cast<double>(t.current.N()));
}

TEST(Matcher, SearchForTriangulationRespectsEpipolarGeometry) {
  TwoViews t;
  BuildTwoViews(&t, /*with_points=*/false);
  t.current.T_cam_world = t.T_cw1;
  auto kf1 = std::make_shared<KeyFrame>(t.map.NewKeyFrameId(), t.current);
  std::vector<std::pair<int, int>> pairs;
  const Matcher matcher(0.6, false);
  matcher.SearchForTriangulation(*t.kf, *kf1, &pairs);
  ASSERT_GT(pairs.size(), 300u);
  for (const auto& [i1, i2] : pairs) EXPECT_EQ(t.point_of_kf[i1], t.point_of_cur[i2]);
  // A wrong relative pose breaks the epipolar constraint for most pairs.
  kf1->SetPose(
      geometry::SE3(geometry::SO3::Exp(Eigen::Vector3d(0.1, 0.2, 0)), Eigen::Vector3d(0.5, 0, 0)) *
      t.T_cw1);
  std::vector<std::pair<int, int>> wrong;
  matcher.SearchForTriangulation(*t.kf, *kf1, &wrong);
  EXPECT_LT(wrong.size(), pairs.size() / 4);
}

TEST(Matcher, FuseMergesDuplicates) {
  TwoViews t;
  BuildTwoViews(&t);
  // Keyframe 1 with its own duplicate of every point it sees.
  t.current.T_cam_world = t.T_cw1;
  auto kf1 = std::make_shared<KeyFrame>(t.map.NewKeyFrameId(), t.current);
  t.map.AddKeyFrame(kf1);
  for (size_t i = 0; i < kf1->N(); ++i) {
    auto mp = std::make_shared<MapPoint>(t.map.NewMapPointId(), t.scene.points[t.point_of_cur[i]],
                                         kf1->id());
    t.map.AddMapPoint(mp);
    t.map.AddObservation(mp, kf1, static_cast<int>(i));
    t.map.UpdateNormalAndDepth(*mp);
    t.map.ComputeDistinctiveDescriptor(*mp);
  }
  const size_t before = t.map.NumMapPoints();
  const Matcher matcher;
  const std::vector<std::shared_ptr<MapPoint>> points(t.last.map_points.begin(),
                                                      t.last.map_points.end());
  const int fused = matcher.Fuse(kf1, points, t.map);
  EXPECT_GT(fused, 300);
  EXPECT_EQ(t.map.NumMapPoints(), before - static_cast<size_t>(fused));
  // Every keypoint of kf1 seen by kf0 now shares kf0's point (same scene point).
  int shared = 0;
  for (size_t i = 0; i < kf1->N(); ++i) {
    const auto& mp = kf1->map_point(i);
    ASSERT_TRUE(mp);
    EXPECT_LT((mp->position() - t.scene.points[t.point_of_cur[i]]).norm(), 1e-9);
    if (mp->observations().size() == 2) ++shared;
  }
  EXPECT_EQ(shared, fused);
}

}  // namespace
}  // namespace hsdslam::sparse
