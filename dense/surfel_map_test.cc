#include "dense/surfel_map.h"

#include <cmath>
#include <stdexcept>

#include <gtest/gtest.h>

namespace hsdslam::dense {
namespace {

Surfel At(float x, float y, float z, float c = 1.0f, int t = 0) {
  Surfel s;
  s.position = {x, y, z};
  s.normal = {0, 0, -1};
  s.radius = 0.01f;
  s.confidence = c;
  s.t = s.t0 = t;
  return s;
}

TEST(SurfelMap, OptionsCheck) {
  SurfelMapOptions o;
  EXPECT_NO_THROW(o.Check());
  o.block_size_m = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.time_window = 0;
  EXPECT_THROW(SurfelMap{o}, std::invalid_argument);
}

TEST(SurfelMap, AddGetRemove) {
  SurfelMap map;
  const SurfelHandle a = map.Add(At(0.1f, 0, 2));
  const SurfelHandle b = map.Add(At(0.2f, 0, 2));
  map.Add(At(5, 0, 2));
  EXPECT_EQ(map.size(), 3u);
  EXPECT_EQ(map.NumBlocks(), 2u);
  EXPECT_FLOAT_EQ(map.Get(b).position.x(), 0.2f);
  map.Remove({a, a});
  EXPECT_EQ(map.size(), 2u);
  EXPECT_THROW(map.Add(At(std::nanf(""), 0, 0)), std::invalid_argument);
}

TEST(SurfelMap, FrustumCullingVisitsOnlyBlocksInView) {
  SurfelMap map;
  map.Add(At(0, 0, 3));     // ahead
  map.Add(At(0, 0, -3));    // behind
  map.Add(At(30, 0, 3));    // far to the side
  map.Add(At(0, 0, 200));   // beyond max depth
  const geometry::PinholeCamera cam(64, 48, 50, 50, 32, 24);
  const auto blocks = map.BlocksInView(cam, geometry::SE3(), 0.1f, 80.0f, 0, TimeFilter::kAll);
  ASSERT_EQ(blocks.size(), 1u);
  EXPECT_FLOAT_EQ(map.block(blocks[0]).surfels[0].position.z(), 3.0f);
}

TEST(SurfelMap, TimeFiltersAndUnstableTimeout) {
  SurfelMapOptions o;
  o.time_window = 10;
  SurfelMap map(o);
  map.Add(At(0, 0, 3, 20.0f, 0));   // stable, old
  map.Add(At(5, 0, 3, 1.0f, 25));   // unstable, recent
  const geometry::PinholeCamera cam(64, 48, 10, 10, 32, 24);
  EXPECT_EQ(map.BlocksInView(cam, {}, 0.1f, 80, 30, TimeFilter::kActive).size(), 1u);
  EXPECT_EQ(map.BlocksInView(cam, {}, 0.1f, 80, 30, TimeFilter::kInactive).size(), 1u);
  EXPECT_EQ(map.RemoveTimedOutUnstable(40, 20), 0u);
  EXPECT_EQ(map.RemoveTimedOutUnstable(46, 20), 1u);
  EXPECT_EQ(map.size(), 1u);
  EXPECT_EQ(map.CountStable(), 1u);
}

TEST(SurfelMap, TransformMovesSurfelsAndRebuildsTheIndex) {
  SurfelMap map;
  map.Add(At(0.5f, 0, 3, 20.0f, 0));  // stable
  map.Add(At(0.6f, 0, 3, 1.0f, 5));   // unstable
  ASSERT_EQ(map.NumBlocks(), 1u);
  // Shift one surfel across many blocks, out of the camera's view; the other stays in view.
  map.Transform([](Surfel& s) {
    if (s.t == 5) s.position.x() += 40.0f;
  });
  EXPECT_EQ(map.size(), 2u);
  EXPECT_EQ(map.NumBlocks(), 2u);
  const geometry::PinholeCamera cam(64, 48, 50, 50, 32, 24);
  const auto blocks = map.BlocksInView(cam, geometry::SE3(), 0.1f, 80.0f, 0, TimeFilter::kAll);
  ASSERT_EQ(blocks.size(), 1u);
  ASSERT_EQ(map.block(blocks[0]).surfels.size(), 1u);
  EXPECT_FLOAT_EQ(map.block(blocks[0]).surfels[0].position.x(), 0.5f);
  // The block bounds followed the move: the old disc bounds are gone.
  EXPECT_GE(map.block(blocks[0]).lo.x(), 0.48f);
  EXPECT_LE(map.block(blocks[0]).hi.x(), 0.52f);
  // The time bounds and the unstable set were rebuilt too.
  EXPECT_EQ(map.block(blocks[0]).max_t, 0);
  EXPECT_EQ(map.RemoveTimedOutUnstable(100, 20), 1u);
  EXPECT_EQ(map.size(), 1u);

  // A function producing NaNs is refused and the map is left as it was.
  EXPECT_THROW(map.Transform([](Surfel& s) { s.position.y() = std::nanf(""); }),
               std::invalid_argument);
  EXPECT_EQ(map.size(), 1u);
  float x = 0.0f;
  map.ForEach([&](const Surfel& s) { x = s.position.x(); });
  EXPECT_FLOAT_EQ(x, 0.5f);
}

}  // namespace
}  // namespace hsdslam::dense
