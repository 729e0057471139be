#include "depth/depth_source.h"

#include <gtest/gtest.h>

#include <fstream>
#include <opencv2/imgcodecs.hpp>

#include "depth/npy.h"
#include "eval/depth_metrics.h"
#include "io/depth_image.h"
#include "io/error.h"
#include "synth/synth.h"
#include "tests/testing.h"

namespace hsdslam::depth {
namespace {

// A two-frame in-memory sequence with a depth channel, for the sources that read folders.
class FakeSequence : public io::Sequence {
 public:
  explicit FakeSequence(std::filesystem::path root) : root_(std::move(root)) {}
  std::string Format() const override { return "fake"; }
  std::filesystem::path Root() const override { return root_; }
  size_t NumFrames() const override { return 2; }
  io::Frame LoadFrame(size_t i) const override {
    io::Frame f;
    f.index = i;
    f.name = FrameName(i);
    f.gray = cv::Mat(6, 8, CV_8U, cv::Scalar(100));
    f.depth = cv::Mat(6, 8, CV_32F, cv::Scalar(2.0f + static_cast<float>(i)));
    return f;
  }
  double Timestamp(size_t i) const override { return 0.1 * static_cast<double>(i); }
  std::string FrameName(size_t i) const override { return "00000" + std::to_string(i); }
  geometry::PinholeCamera Camera() const override { return {8, 6, 10, 10, 4, 3}; }
  double RateHz() const override { return 10; }
  std::vector<io::Channel> Channels() const override { return {io::Channel::kDepth}; }
  std::optional<geometry::SE3> GroundTruth(size_t) const override { return std::nullopt; }

 private:
  std::filesystem::path root_;
};

TEST(DepthSource, FileFolderReadsPngNpyAndPfm) {
  const auto dir = testing::TempDir("file");
  FakeSequence seq(dir);
  cv::Mat d(6, 8, CV_32F, cv::Scalar(3.5f));
  io::WriteDepthPng(dir / "000000.png", d);
  cv::Mat half(3, 4, CV_32F, cv::Scalar(7.25f));  // another tool's lower resolution
  WriteNpy(dir / "000001.npy", half);
  DepthSourceOptions o;
  o.source = "file";
  o.depth_dir = dir;
  auto src = MakeDepthSource(o);
  src->CheckSequence(seq);
  const DepthMap a = src->Compute(seq, 0);
  EXPECT_TRUE(a.valid);
  EXPECT_FLOAT_EQ(a.depth.at<float>(2, 3), 3.5f);
  const DepthMap b = src->Compute(seq, 1);
  ASSERT_EQ(b.depth.size(), cv::Size(8, 6));
  EXPECT_FLOAT_EQ(b.depth.at<float>(5, 7), 7.25f);

  cv::Mat pfm(6, 8, CV_32F, cv::Scalar(4.0f));
  pfm.at<float>(0, 0) = std::numeric_limits<float>::quiet_NaN();
  ASSERT_TRUE(cv::imwrite((dir / "x.pfm").string(), pfm));
  const cv::Mat back = ReadDepthFile(dir / "x.pfm");
  EXPECT_FLOAT_EQ(back.at<float>(0, 0), 0.0f);  // NaN = no data
  EXPECT_FLOAT_EQ(back.at<float>(3, 3), 4.0f);

  // A frame without a file is marked invalid, not a crash.
  std::filesystem::remove(dir / "000001.npy");
  EXPECT_FALSE(src->Compute(seq, 1).valid);
  EXPECT_TRUE(b.warnings.empty());  // the half-size map has the camera's aspect ratio
  // A map of another shape is not this image's: no depth, and a warning that names both sizes.
  WriteNpy(dir / "000001.npy", cv::Mat(7, 9, CV_32F, cv::Scalar(9.0f)));
  const DepthMap odd = src->Compute(seq, 1);
  EXPECT_FALSE(odd.valid);
  ASSERT_EQ(odd.depth.size(), cv::Size(8, 6));
  EXPECT_EQ(cv::countNonZero(odd.depth), 0);
  ASSERT_EQ(odd.warnings.size(), 1u);
  EXPECT_NE(odd.warnings[0].find("9x7"), std::string::npos) << odd.warnings[0];
  EXPECT_NE(odd.warnings[0].find("8x6"), std::string::npos) << odd.warnings[0];
  // An 8-bit PNG is not a depth map; the error names the file.
  cv::imwrite((dir / "000000.png").string(), cv::Mat(6, 8, CV_8U, cv::Scalar(1)));
  try {
    src->Compute(seq, 0);
    FAIL() << "no throw";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("000000.png"), std::string::npos);
  }
}

TEST(DepthSource, PredictedSensorAndErrors) {
  const auto dir = testing::TempDir("pred");
  FakeSequence seq(dir);
  DepthSourceOptions o;
  o.source = "predicted";
  auto pred = MakeDepthSource(o);
  EXPECT_THROW(pred->CheckSequence(seq), io::IoError);  // no predicted_depth/ yet
  std::filesystem::create_directories(dir / "predicted_depth");
  io::WriteDepthPng(dir / "predicted_depth" / "000001.png",
                    cv::Mat(6, 8, CV_32F, cv::Scalar(9.0f)));
  pred->CheckSequence(seq);
  EXPECT_FLOAT_EQ(pred->Compute(seq, 1).depth.at<float>(1, 1), 9.0f);

  o.source = "sensor";
  auto sensor = MakeDepthSource(o);
  sensor->CheckSequence(seq);
  EXPECT_FLOAT_EQ(sensor->Compute(seq, 1).depth.at<float>(0, 0), 3.0f);

  for (const char* name : {"stereo", "lidar", "gt"}) {
    o.source = name;
    EXPECT_THROW(MakeDepthSource(o)->CheckSequence(seq), std::invalid_argument) << name;
  }
  o.source = "magic";
  EXPECT_THROW(MakeDepthSource(o), std::invalid_argument);
  o.source = "file";
  o.depth_dir.clear();
  EXPECT_THROW(MakeDepthSource(o), std::invalid_argument);
  o.source = "network";  // no model
  EXPECT_THROW(MakeDepthSource(o), std::invalid_argument);
  // Ground scale without a camera height fails before the first frame.
  o.source = "sensor";
  o.scale.method = ScaleMethod::kGround;
  EXPECT_THROW(MakeDepthSource(o)->CheckSequence(seq), std::invalid_argument);
}

TEST(DepthSource, EachSourceStatesItsNoiseModel) {
  const auto dir = testing::TempDir("noise");
  FakeSequence seq(dir);
  DepthSourceOptions o;
  o.source = "sensor";
  EXPECT_EQ(MakeDepthSource(o)->Noise(seq).kind, io::DepthNoiseKind::kStructuredLight);
  o.source = "gt";
  EXPECT_EQ(MakeDepthSource(o)->Noise(seq).kind, io::DepthNoiseKind::kExact);
  o.source = "lidar";
  EXPECT_EQ(MakeDepthSource(o)->Noise(seq).kind, io::DepthNoiseKind::kConstant);
  o.source = "predicted";
  o.relative_sigma = 0.07;
  const io::DepthNoiseModel pred = MakeDepthSource(o)->Noise(seq);
  EXPECT_EQ(pred.kind, io::DepthNoiseKind::kRelative);
  EXPECT_NEAR(pred.Sigma(10.0), 0.7, 1e-12);
  // Scale recovery keeps the inner source's model.
  o.scale.method = ScaleMethod::kGround;
  EXPECT_EQ(MakeDepthSource(o)->Noise(seq).kind, io::DepthNoiseKind::kRelative);
  o.relative_sigma = 0.0;
  EXPECT_THROW(MakeDepthSource(o), std::invalid_argument);
}

// ---- Real data: KITTI raw drive 0001, frames 5, 25, 45, 65, 85 carry depth ground truth. ----

std::filesystem::path KittiDrive() {
  return testing::SharedData("kitti-raw/2011_09_26/2011_09_26_drive_0001_sync");
}

struct SourceEval {
  eval::DepthEvaluation plain, median;
  std::vector<double> ground_heights;
};

// Runs `source` over the frames with ground truth and evaluates (cap 80 m).
SourceEval EvaluateOnKitti(DepthSource& source, const io::Sequence& seq) {
  source.CheckSequence(seq);
  eval::DepthEvalOptions eo;
  eo.cap_m = 80.0;
  eval::DepthEvalOptions em = eo;
  em.median_scaling = true;
  std::vector<eval::ImageDepthResult> plain, median;
  SourceEval out;
  for (size_t i = 0; i < seq.NumFrames(); ++i) {
    const auto gt = seq.LoadGroundTruthDepth(i);
    if (!gt) continue;
    const DepthMap d = source.Compute(seq, i);
    EXPECT_TRUE(d.valid) << seq.FrameName(i);
    const auto r = eval::EvaluateDepthImage(d.depth, *gt, eo);
    const auto rm = eval::EvaluateDepthImage(d.depth, *gt, em);
    if (r) plain.push_back(*r);
    if (rm) median.push_back(*rm);
    if (const auto plane = FitGroundPlane(d.depth, seq.Camera(), GroundPlaneOptions{})) {
      out.ground_heights.push_back(plane->height);
    }
  }
  EXPECT_EQ(plain.size(), 5u);
  out.plain = eval::Accumulate(plain);
  out.median = eval::Accumulate(median);
  return out;
}

TEST(DepthSourceKitti, StereoIsAccurateAndGivesTheCameraHeight) {
  HSDSLAM_REQUIRE_DATA(KittiDrive());
  const auto seq = io::OpenSequence(KittiDrive());
  DepthSourceOptions o;
  o.source = "stereo";
  auto src = MakeDepthSource(o);
  const SourceEval e = EvaluateOnKitti(*src, *seq);
  std::printf("stereo: AbsRel %.4f (median-scaled %.4f)\n", e.plain.mean.abs_rel,
              e.median.mean.abs_rel);
  EXPECT_LT(e.plain.mean.abs_rel, 0.10);
  ASSERT_EQ(e.ground_heights.size(), 5u);
  for (const double h : e.ground_heights) {
    std::printf("stereo ground height %.3f m, scale %.4f\n", h, 1.65 / h);
    EXPECT_NEAR(1.65 / h, 1.0, 0.05);
  }
}

TEST(DepthSourceKitti, LidarAndGroundTruthSources) {
  HSDSLAM_REQUIRE_DATA(KittiDrive());
  const auto seq = io::OpenSequence(KittiDrive());
  for (const char* name : {"lidar", "gt"}) {
    DepthSourceOptions o;
    o.source = name;
    auto src = MakeDepthSource(o);
    const SourceEval e = EvaluateOnKitti(*src, *seq);
    std::printf("%s: AbsRel %.4f\n", name, e.plain.mean.abs_rel);
    // The raw scan is the benchmark ground truth's input; gt is exact.
    EXPECT_LT(e.plain.mean.abs_rel, std::string(name) == "gt" ? 1e-6 : 0.10);
  }
}

// The indoor networks know nothing of scale: LiDAR least-squares scaling must do at least as well
// as per-image median scaling with the ground truth itself.
TEST(DepthSourceKitti, LidarScaleOnNetworkDepth) {
  HSDSLAM_REQUIRE_DATA(KittiDrive());
  const auto model = testing::SharedDir() / "models" / "fastdepth-nyu.onnx";
  HSDSLAM_REQUIRE_DATA(model);
  const auto seq = io::OpenSequence(KittiDrive());
  DepthSourceOptions o;
  o.source = "network";
  o.network = DefaultOnnxOptions(model);
  auto raw = MakeDepthSource(o);
  const SourceEval unscaled = EvaluateOnKitti(*raw, *seq);
  o.scale.method = ScaleMethod::kLidar;
  auto lidar = MakeDepthSource(o);
  const SourceEval ls = EvaluateOnKitti(*lidar, *seq);
  o.scale.lidar_fit = LidarFit::kRelative;
  auto lidar_rel = MakeDepthSource(o);
  const SourceEval rel = EvaluateOnKitti(*lidar_rel, *seq);
  std::printf("network: AbsRel raw %.4f, median-scaled %.4f, lidar LS %.4f, lidar relative %.4f\n",
              unscaled.plain.mean.abs_rel, unscaled.median.mean.abs_rel, ls.plain.mean.abs_rel,
              rel.plain.mean.abs_rel);
  EXPECT_LE(rel.plain.mean.abs_rel, unscaled.median.mean.abs_rel + 1e-9);
  EXPECT_LT(ls.plain.mean.abs_rel, unscaled.plain.mean.abs_rel);
}

// ---- Rendered sequence (synth/): network-like predicted depth with a global scale error. ----

namespace rendered {

struct Result {
  double raw_error = 0;    // |global scale of the predictions - 1|
  double fit_error = 0;    // after ground-plane scale, normal fitted
  double level_error = 0;  // after ground-plane scale, normal = camera up axis
  double exact_error = 0;  // worst frame of the fit on the exact depth: |1.65 / height - 1|
};

// Frames spread over the 100-frame "short" drive: the synth's smooth distortion field drifts
// from frame to frame, so spread frames sample it as a long run does.
Result GroundScaleOnRenderedDrive(uint64_t seed) {
  synth::SynthOptions so;
  so.preset = synth::Preset::kShort;
  so.seed = seed;
  so.width = 620;
  so.height = 188;
  so.lidar = false;
  so.shadows = false;
  const synth::SynthScene scene(so);
  const double global = synth::PredictedDepthScale(so.predicted, seed);
  std::vector<double> fit, level;
  Result r;
  GroundPlaneOptions g;
  GroundPlaneOptions gl = g;
  gl.fixed_normal = true;
  for (size_t i = 0; i < scene.NumFrames(); i += 10) {
    const synth::SynthFrame f = scene.RenderFrame(i, false, false);
    if (auto s = GroundPlaneScale(f.depth, scene.Camera(), 1.65, g)) {
      r.exact_error = std::max(r.exact_error, std::abs(*s - 1.0));
    } else {
      r.exact_error = 1.0;
    }
    if (auto s = GroundPlaneScale(f.predicted_depth, scene.Camera(), 1.65, g)) fit.push_back(*s);
    if (auto s = GroundPlaneScale(f.predicted_depth, scene.Camera(), 1.65, gl)) {
      level.push_back(*s);
    }
  }
  EXPECT_GE(fit.size(), 8u);
  EXPECT_GE(level.size(), 8u);
  // The sequence's scale is the median of the frame scales (ScaleSmoother over the whole run).
  ScaleSmoother sf(1000), sl(1000);
  for (const double s : fit) sf.Add(s);
  for (const double s : level) sl.Add(s);
  r.raw_error = std::abs(global - 1.0);
  r.fit_error = std::abs(sf.Current().value_or(0) * global - 1.0);
  r.level_error = std::abs(sl.Current().value_or(0) * global - 1.0);
  return r;
}

}  // namespace rendered

TEST(DepthSourceRendered, GroundPlaneScaleFixesTheGlobalScale) {
  // Seed 1: the predictions are 6.1% too large.
  const rendered::Result r = rendered::GroundScaleOnRenderedDrive(1);
  std::printf(
      "rendered seed 1: global scale error raw %.4f, ground(fit) %.4f, ground(level) %.4f; "
      "exact depth, worst frame %.4f\n",
      r.raw_error, r.fit_error, r.level_error, r.exact_error);
  // On the exact depth the road is found in every frame: only the car's heave (1 cm) is left.
  EXPECT_LT(r.exact_error, 0.01);
  EXPECT_GT(r.raw_error, 0.05);
  EXPECT_LT(r.level_error, 0.03);
  EXPECT_LT(r.fit_error, 0.035);
}

// The whole chain on a written sequence: `predicted` source, ground scale, evaluation.
TEST(DepthSourceRendered, PredictedSourceWithGroundScale) {
  const auto dir = testing::TempDir("town");
  synth::SynthOptions so;
  so.preset = synth::Preset::kShort;
  so.frames = 4;
  so.seed = 2;
  so.width = 620;
  so.height = 188;
  so.lidar = false;
  so.shadows = false;
  synth::WriteSynthSequence(dir, so);
  const auto seq = io::OpenSequence(dir / "sequences" / "00");
  DepthSourceOptions o;
  o.source = "predicted";
  o.scale.method = ScaleMethod::kGround;
  o.scale.window = 4;
  auto src = MakeDepthSource(o);
  src->CheckSequence(*seq);  // camera height from the sequence (1.65 m)
  eval::DepthEvalOptions eo;
  std::vector<eval::ImageDepthResult> res;
  for (size_t i = 0; i < seq->NumFrames(); ++i) {
    const DepthMap d = src->Compute(*seq, i);
    ASSERT_TRUE(d.valid);
    ASSERT_TRUE(d.scale && d.scale->known);
    const auto gt = seq->LoadGroundTruthDepth(i);
    ASSERT_TRUE(gt.has_value());
    res.push_back(*eval::EvaluateDepthImage(d.depth, *gt, eo));
  }
  // The corruption (8% scale, 6% distortion, blur) leaves AbsRel of a few percent.
  EXPECT_LT(eval::Accumulate(res).mean.abs_rel, 0.10);
}

}  // namespace
}  // namespace hsdslam::depth
