#include "pipeline/options_json.h"

#include <gtest/gtest.h>

#include <stdexcept>

namespace hsdslam::pipeline {
namespace {

TEST(OptionsJson, EveryModuleRoundTripsThroughText) {
  HybridSlamOptions h;
  h.sparse.orb.num_features = 1234;
  h.dense.tracker.w_rgb = 0.25f;
  h.dense.tracker.iterations = {7, 5, 3};
  h.deformation.node_every_n_surfels = 77;
  const nlohmann::json j = nlohmann::json::parse(ToJson(h).dump(2));
  HybridSlamOptions back;
  MergeJson(j, "run", &back);
  EXPECT_EQ(ToJson(back), ToJson(h));
  EXPECT_EQ(back.sparse.orb.num_features, 1234);
  EXPECT_EQ(back.dense.tracker.w_rgb, 0.25f);  // floats survive the text form exactly
  EXPECT_EQ(back.dense.tracker.iterations[0], 7);

  depth::DepthSourceOptions d;
  d.source = "gt";
  d.scale.method = depth::ScaleMethod::kGround;
  d.network.resize = depth::ResizePolicy::kBottomCrop;
  const nlohmann::json dj = ToJson(d);
  EXPECT_EQ(dj["scale"]["method"], "ground");  // enums by their command-line names
  EXPECT_EQ(dj["network"]["resize"], "bottom-crop");
  depth::DepthSourceOptions dback;
  MergeJson(nlohmann::json::parse(dj.dump()), "depth", &dback);
  EXPECT_EQ(ToJson(dback), dj);
}

TEST(OptionsJson, APartialObjectChangesOnlyWhatItNames) {
  sparse::SparseSlamOptions o;
  o.th_depth = 33;
  MergeJson(nlohmann::json::parse(R"({"orb": {"num_features": 500}, "depth_weight": 4})"), "sparse",
            &o);
  EXPECT_EQ(o.orb.num_features, 500);
  EXPECT_EQ(o.depth_weight, 4.0);
  EXPECT_EQ(o.th_depth, 33.0);  // kept
  EXPECT_EQ(o.orb.num_levels, sparse::OrbExtractorOptions{}.num_levels);
}

TEST(OptionsJson, UnknownKeysAndWrongTypesAreErrorsNamingThem) {
  dense::DenseSlamOptions o;
  try {
    MergeJson(nlohmann::json::parse(R"({"tracker": {"w_rbg": 1}})"), "dense", &o);
    FAIL() << "a typo was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("dense.tracker.w_rbg"), std::string::npos) << e.what();
  }
  EXPECT_THROW(MergeJson(nlohmann::json::parse(R"({"tracker": 3})"), "dense", &o),
               std::invalid_argument);
  EXPECT_THROW(MergeJson(nlohmann::json::parse(R"({"skip_repeated_depth": "yes"})"), "dense", &o),
               std::invalid_argument);
  EXPECT_THROW(MergeJson(nlohmann::json::parse("[1]"), "dense", &o), std::invalid_argument);
}

// An enum name with a typo must not become the enum's first value.
TEST(OptionsJson, UnknownEnumNamesAreErrors) {
  dense::DenseSlamOptions o;
  try {
    MergeJson(nlohmann::json::parse(R"({"fusion": {"noise": {"kind": "relatve"}}})"), "dense", &o);
    FAIL() << "an unknown enum name was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("dense.fusion.noise.kind"), std::string::npos)
        << e.what();
  }
  MergeJson(nlohmann::json::parse(R"({"fusion": {"noise": {"kind": "stereo"}}})"), "dense", &o);
  EXPECT_EQ(o.fusion.noise.kind, io::DepthNoiseKind::kStereo);
  HybridSlamOptions h;
  EXPECT_THROW(MergeJson(nlohmann::json::parse(R"({"mode": "HL"})"), "hybrid", &h),
               std::invalid_argument);
}

}  // namespace
}  // namespace hsdslam::pipeline
