#include "sparse/vocabulary.h"

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <random>
#include <set>
#include <string>

#include <gtest/gtest.h>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "io/error.h"
#include "sparse/keyframe_database.h"
#include "sparse/orb_extractor.h"
#include "tests/testing.h"

namespace hsdslam::sparse {
namespace {

// `clusters` random centres, each with `per_cluster` copies that have `flips` random bits flipped.
std::vector<cv::Mat> SyntheticImages(int clusters, int per_cluster, int flips, int images,
                                     uint32_t seed, std::vector<int>* labels = nullptr) {
  std::mt19937 rng(seed);
  std::vector<cv::Mat> centres;
  for (int c = 0; c < clusters; ++c) {
    cv::Mat d(1, 32, CV_8UC1);
    for (int b = 0; b < 32; ++b) d.at<uint8_t>(0, b) = static_cast<uint8_t>(rng());
    centres.push_back(d);
  }
  std::vector<cv::Mat> out(images);
  if (labels != nullptr) labels->clear();
  for (int c = 0; c < clusters; ++c) {
    for (int i = 0; i < per_cluster; ++i) {
      cv::Mat d = centres[c].clone();
      for (int f = 0; f < flips; ++f) {
        const int bit = static_cast<int>(rng() % 256);
        d.at<uint8_t>(0, bit / 8) ^= static_cast<uint8_t>(1u << (bit % 8));
      }
      out[(c * per_cluster + i) % images].push_back(d);
      if (labels != nullptr) labels->push_back(c);
    }
  }
  return out;
}

TEST(VocabularyOptions, CheckRejectsBadValues) {
  VocabularyOptions o;
  EXPECT_NO_THROW(o.Check());
  o.branching = 1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.depth = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.kmeans_iterations = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = {};
  o.branching = 100;
  o.depth = 6;  // 1e12 words
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

TEST(Vocabulary, TrainRejectsBadInput) {
  EXPECT_THROW(Vocabulary::Train({}, VocabularyOptions{}), std::invalid_argument);
  EXPECT_THROW(Vocabulary::Train({cv::Mat()}, VocabularyOptions{}), std::invalid_argument);
  EXPECT_THROW(Vocabulary::Train({cv::Mat(3, 16, CV_8UC1, cv::Scalar(1)),
                                  cv::Mat(3, 16, CV_8UC1, cv::Scalar(2))},
                                 VocabularyOptions{}),
               std::invalid_argument);
  // One image: every idf would be log(1/1) = 0.
  EXPECT_THROW(Vocabulary::Train({cv::Mat(50, 32, CV_8UC1, cv::Scalar(1)), cv::Mat()},
                                 VocabularyOptions{}),
               std::invalid_argument);
  Vocabulary empty;
  EXPECT_TRUE(empty.Empty());
  BowVector bow;
  empty.Transform(cv::Mat(2, 32, CV_8UC1, cv::Scalar(3)), &bow, nullptr);
  EXPECT_TRUE(bow.empty());
}

TEST(Vocabulary, KMajorityRecoversSeparatedClusters) {
  std::vector<int> labels;
  const auto images = SyntheticImages(6, 200, 12, 30, 3, &labels);
  VocabularyOptions o;
  o.branching = 6;
  o.depth = 1;
  const Vocabulary voc = Vocabulary::Train(images, o);
  EXPECT_EQ(voc.NumWords(), 6u);
  // Every cluster maps onto one word, and different clusters onto different words.
  std::map<int, std::set<uint32_t>> words_of_cluster;
  // SyntheticImages dealt descriptor j of the sequence to image j % 30, in order.
  std::vector<int> next_row(images.size(), 0);
  for (size_t j = 0; j < labels.size(); ++j) {
    const size_t img = j % images.size();
    const uint32_t w = voc.WordOf(images[img].ptr<uint8_t>(next_row[img]++));
    words_of_cluster[labels[j]].insert(w);
  }
  std::set<uint32_t> used;
  for (const auto& [c, words] : words_of_cluster) {
    EXPECT_EQ(words.size(), 1u) << "cluster " << c;
    used.insert(*words.begin());
  }
  EXPECT_EQ(used.size(), 6u);
}

TEST(Vocabulary, DeterministicFromSeedAndTransformInvariants) {
  const auto images = SyntheticImages(40, 60, 30, 20, 11);
  VocabularyOptions o;
  o.branching = 5;
  o.depth = 3;
  o.seed = 42;
  const Vocabulary a = Vocabulary::Train(images, o);
  o.parallel = false;
  const Vocabulary b = Vocabulary::Train(images, o);
  o.seed = 43;
  const Vocabulary c = Vocabulary::Train(images, o);
  ASSERT_GT(a.NumWords(), 20u);
  EXPECT_LE(a.NumWords(), 125u);
  const auto dir = testing::TempDir("voc");
  a.Save(dir / "a.voc");
  b.Save(dir / "b.voc");
  c.Save(dir / "c.voc");
  auto bytes = [](const std::filesystem::path& p) {
    std::ifstream in(p, std::ios::binary);
    return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  };
  EXPECT_EQ(bytes(dir / "a.voc"), bytes(dir / "b.voc"));  // same seed, serial or parallel
  EXPECT_NE(bytes(dir / "a.voc"), bytes(dir / "c.voc"));

  for (const cv::Mat& d : images) {
    BowVector bow;
    FeatureVector fv;
    a.Transform(d, &bow, &fv, 1);
    double sum = 0.0;
    for (const auto& [w, v] : bow) {
      EXPECT_LT(w, a.NumWords());
      EXPECT_GT(v, 0.0);
      sum += v;
    }
    EXPECT_NEAR(sum, 1.0, 1e-12);
    // The direct index lists each weighted feature exactly once.
    std::vector<int> seen(d.rows, 0);
    for (const auto& [node, idx] : fv) {
      EXPECT_LT(node, a.NumNodes());
      for (int i : idx) ++seen[i];
    }
    for (int s : seen) EXPECT_LE(s, 1);
    FeatureVector fv_root;
    a.Transform(d, &bow, &fv_root, 10);  // above the root: everything under node 0
    ASSERT_EQ(fv_root.size(), 1u);
    EXPECT_EQ(fv_root.begin()->first, 0u);
  }
}

TEST(Vocabulary, L1Score) {
  const BowVector a = {{1, 0.5}, {4, 0.25}, {9, 0.25}};
  const BowVector b = {{2, 0.6}, {3, 0.4}};
  const BowVector c = {{1, 0.25}, {4, 0.75}};
  EXPECT_DOUBLE_EQ(Vocabulary::Score(a, a), 1.0);
  EXPECT_DOUBLE_EQ(Vocabulary::Score(a, b), 0.0);
  // 1 - |a - c|_1 / 2 = 1 - (0.25 + 0.5 + 0.25) / 2
  EXPECT_DOUBLE_EQ(Vocabulary::Score(a, c), 0.5);
  EXPECT_DOUBLE_EQ(Vocabulary::Score(a, c), Vocabulary::Score(c, a));
  EXPECT_DOUBLE_EQ(Vocabulary::Score({}, a), 0.0);
}

TEST(Vocabulary, SaveLoadRoundTripAndBadFiles) {
  const auto images = SyntheticImages(30, 50, 25, 15, 5);
  VocabularyOptions o;
  o.branching = 4;
  o.depth = 3;
  const Vocabulary voc = Vocabulary::Train(images, o);
  const auto dir = testing::TempDir("voc");
  const auto file = dir / "v.voc";
  voc.Save(file);
  const Vocabulary loaded = Vocabulary::Load(file);
  EXPECT_EQ(loaded.NumWords(), voc.NumWords());
  EXPECT_EQ(loaded.NumNodes(), voc.NumNodes());
  EXPECT_EQ(loaded.Branching(), 4);
  EXPECT_EQ(loaded.Depth(), 3);
  for (const cv::Mat& d : images) {
    BowVector b1, b2;
    FeatureVector f1, f2;
    voc.Transform(d, &b1, &f1, 1);
    loaded.Transform(d, &b2, &f2, 1);
    EXPECT_EQ(b1, b2);
    EXPECT_EQ(f1, f2);
  }

  std::ifstream in(file, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto write = [&](const std::string& name, const std::string& content) {
    std::ofstream out(dir / name, std::ios::binary);
    out.write(content.data(), static_cast<std::streamsize>(content.size()));
    return dir / name;
  };
  EXPECT_THROW(Vocabulary::Load(dir / "missing.voc"), io::IoError);
  EXPECT_THROW(Vocabulary::Load(write("empty.voc", "")), io::IoError);
  EXPECT_THROW(Vocabulary::Load(write("text.voc", "# DBoW2 text vocabulary\n10 6 0 0\n")),
               io::IoError);
  EXPECT_THROW(Vocabulary::Load(write("trunc.voc", bytes.substr(0, bytes.size() / 2))),
               io::IoError);
  EXPECT_THROW(Vocabulary::Load(write("trunc1.voc", bytes.substr(0, bytes.size() - 1))),
               io::IoError);
  EXPECT_THROW(Vocabulary::Load(write("long.voc", bytes + "x")), io::IoError);
  std::string flipped = bytes;
  flipped[bytes.size() / 2] = static_cast<char>(flipped[bytes.size() / 2] ^ 0x10);
  EXPECT_THROW(Vocabulary::Load(write("flip.voc", flipped)), io::IoError);
  std::string header = bytes;
  header[12] = 1;  // branching 1
  EXPECT_THROW(Vocabulary::Load(write("header.voc", header)), io::IoError);
  try {
    Vocabulary::Load(write("named.voc", bytes.substr(0, 40)));
    FAIL() << "expected IoError";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("named.voc"), std::string::npos) << e.what();
  }
}

// Real images: 7-Scenes colour frames and KITTI frames. Each query is a slightly changed copy of
// one of them (noise, a small shift, brighter); it must come back first.
TEST(Vocabulary, RecognisesChangedCopiesOfRealImages) {
  const auto seven = testing::SharedData("7scenes");
  const auto kitti = testing::SharedData("kitti-odometry/sequences/00/image_0");
  HSDSLAM_REQUIRE_DATA(seven);
  HSDSLAM_REQUIRE_DATA(kitti);
  std::vector<cv::Mat> grays;
  std::vector<std::string> names;
  for (int i = 0; i < 600; i += 30) {
    char name[64];
    std::snprintf(name, sizeof(name), "frame-%06d.color.jpg", i);
    grays.push_back(cv::imread((seven / name).string(), cv::IMREAD_GRAYSCALE));
    names.push_back(name);
  }
  for (int i = 0; i < 160; i += 8) {
    char name[64];
    std::snprintf(name, sizeof(name), "%06d.png", i);
    grays.push_back(cv::imread((kitti / name).string(), cv::IMREAD_GRAYSCALE));
    names.push_back(name);
  }
  for (size_t i = 0; i < grays.size(); ++i) ASSERT_FALSE(grays[i].empty()) << names[i];

  OrbExtractorOptions eo;
  eo.num_features = 1000;
  const OrbExtractor orb(eo);
  // A small vocabulary from fewer features per image keeps the test fast (and under ASan).
  OrbExtractorOptions train_eo = eo;
  train_eo.num_features = 300;
  VocabularyOptions vo;
  vo.branching = 10;
  vo.depth = 4;
  const Vocabulary voc = TrainFromImages(grays, OrbExtractor(train_eo), vo);
  EXPECT_GT(voc.NumWords(), 1000u);

  KeyFrameDatabase db;
  std::vector<BowVector> bows(grays.size());
  for (size_t i = 0; i < grays.size(); ++i) {
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
    orb.Extract(grays[i], &kps, &desc);
    voc.Transform(desc, &bows[i], nullptr);
    db.Add(i, bows[i]);
  }
  std::mt19937 rng(9);
  double min_margin = 1.0;
  for (size_t i = 0; i < grays.size(); ++i) {
    cv::Mat changed;
    const cv::Mat shift = (cv::Mat_<double>(2, 3) << 1, 0, 3, 0, 1, -2);
    cv::warpAffine(grays[i], changed, shift, grays[i].size(), cv::INTER_LINEAR,
                   cv::BORDER_REFLECT_101);
    cv::Mat noise(changed.size(), CV_16SC1);
    cv::RNG noise_rng(rng());
    noise_rng.fill(noise, cv::RNG::NORMAL, 0, 4);
    cv::Mat sum;
    changed.convertTo(sum, CV_16SC1, 1.0, 12.0);  // brighter
    sum += noise;
    sum.convertTo(changed, CV_8UC1);
    std::vector<cv::KeyPoint> kps;
    cv::Mat desc;
    orb.Extract(changed, &kps, &desc);
    BowVector bow;
    voc.Transform(desc, &bow, nullptr);
    const auto candidates = db.Query(bow, {}, 0.0);
    ASSERT_FALSE(candidates.empty()) << names[i];
    EXPECT_EQ(candidates[0].keyframe_id, i) << names[i] << " came back as "
                                            << names[candidates[0].keyframe_id];
    if (candidates.size() > 1) {
      min_margin = std::min(min_margin, candidates[0].score - candidates[1].score);
    }
  }
  std::printf("%zu images, %zu words, smallest best-vs-second score margin %.3f\n", grays.size(),
              voc.NumWords(), min_margin);
}

}  // namespace
}  // namespace hsdslam::sparse
