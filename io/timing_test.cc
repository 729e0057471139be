#include "io/timing.h"

#include <gtest/gtest.h>

#include <stdexcept>

namespace hsdslam::io {
namespace {

TEST(Median, OddEvenAndEmpty) {
  EXPECT_DOUBLE_EQ(Median({3.0, 1.0, 2.0}), 2.0);
  EXPECT_DOUBLE_EQ(Median({4.0, 1.0, 3.0, 2.0}), 2.5);  // numpy: mean of the middle two
  EXPECT_DOUBLE_EQ(Median({}), 0.0);
  EXPECT_DOUBLE_EQ(Median({7.0}), 7.0);
}

TEST(Percentile, InterpolatesBetweenRanks) {
  std::vector<double> v;
  for (int i = 0; i <= 100; ++i) v.push_back(i);
  EXPECT_DOUBLE_EQ(Percentile(v, 99.0), 99.0);
  EXPECT_DOUBLE_EQ(Percentile(v, 0.0), 0.0);
  EXPECT_DOUBLE_EQ(Percentile(v, 100.0), 100.0);
  EXPECT_DOUBLE_EQ(Percentile({0.0, 10.0}, 25.0), 2.5);
  EXPECT_DOUBLE_EQ(Percentile({}, 99.0), 0.0);
  EXPECT_THROW(Percentile(v, 101.0), std::invalid_argument);
  EXPECT_THROW(Percentile(v, -1.0), std::invalid_argument);
}

TEST(MsSince, IsNonNegative) { EXPECT_GE(MsSince(std::chrono::steady_clock::now()), 0.0); }

}  // namespace
}  // namespace hsdslam::io
