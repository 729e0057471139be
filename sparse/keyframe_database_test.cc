#include "sparse/keyframe_database.h"

#include <thread>

#include <gtest/gtest.h>

namespace hsdslam::sparse {
namespace {

TEST(KeyFrameDatabase, QueryRanksExcludesAndFiltersByCommonWords) {
  KeyFrameDatabase db;
  db.Add(10, {{1, 0.25}, {2, 0.25}, {3, 0.25}, {4, 0.25}});  // equal to the query
  db.Add(11, {{1, 0.4}, {2, 0.4}, {3, 0.2}});                 // 3 common words
  db.Add(12, {{1, 0.5}, {9, 0.5}});                           // 1 common word
  db.Add(13, {{7, 0.5}, {8, 0.5}});                           // disjoint
  EXPECT_EQ(db.Size(), 4u);
  const BowVector query = {{1, 0.25}, {2, 0.25}, {3, 0.25}, {4, 0.25}};

  auto all = db.Query(query, {}, 0.0);
  ASSERT_EQ(all.size(), 3u);  // 13 shares no word
  EXPECT_EQ(all[0].keyframe_id, 10u);
  EXPECT_EQ(all[0].common_words, 4);
  EXPECT_DOUBLE_EQ(all[0].score, 1.0);
  EXPECT_EQ(all[1].keyframe_id, 11u);
  EXPECT_EQ(all[1].common_words, 3);
  EXPECT_NEAR(all[1].score, Vocabulary::Score(query, {{1, 0.4}, {2, 0.4}, {3, 0.2}}), 1e-15);
  EXPECT_EQ(all[2].keyframe_id, 12u);
  EXPECT_GE(all[1].score, all[2].score);

  // 0.8 of the best count (4) = 3.2: only keyframe 10 remains; excluding it, 11 is best (3 words)
  // and the bar drops to 2.4.
  auto strict = db.Query(query, {}, 0.8);
  ASSERT_EQ(strict.size(), 1u);
  EXPECT_EQ(strict[0].keyframe_id, 10u);
  auto excluded = db.Query(query, {10}, 0.8);
  ASSERT_EQ(excluded.size(), 1u);
  EXPECT_EQ(excluded[0].keyframe_id, 11u);

  db.Erase(11);
  db.Erase(99);  // unknown: ignored
  EXPECT_EQ(db.Size(), 3u);
  excluded = db.Query(query, {10}, 0.8);
  ASSERT_EQ(excluded.size(), 1u);
  EXPECT_EQ(excluded[0].keyframe_id, 12u);

  // Adding an id again replaces its words.
  db.Add(12, {{7, 1.0}});
  EXPECT_TRUE(db.Query(query, {10}, 0.0).empty());
  EXPECT_EQ(db.Size(), 3u);

  EXPECT_THROW(db.Query(query, {}, 1.5), std::invalid_argument);
  db.Clear();
  EXPECT_EQ(db.Size(), 0u);
  EXPECT_TRUE(db.Query(query, {}, 0.0).empty());
}

TEST(KeyFrameDatabase, ConcurrentAddEraseQuery) {
  KeyFrameDatabase db;
  auto writer = [&db](uint64_t base) {
    for (uint64_t i = 0; i < 300; ++i) {
      db.Add(base + i, {{static_cast<uint32_t>(i % 17), 0.5}, {static_cast<uint32_t>(i % 5), 0.5}});
      if (i % 3 == 0) db.Erase(base + i);
    }
  };
  std::thread a(writer, 0);
  std::thread b(writer, 1000);
  for (int q = 0; q < 200; ++q) {
    const auto result = db.Query({{1, 0.5}, {3, 0.5}}, {}, 0.5);
    for (size_t i = 1; i < result.size(); ++i) EXPECT_GE(result[i - 1].score, result[i].score);
  }
  a.join();
  b.join();
  EXPECT_EQ(db.Size(), 400u);  // 2 x (300 - 100 erased)
}

}  // namespace
}  // namespace hsdslam::sparse
