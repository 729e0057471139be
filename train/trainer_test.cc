#include "train/trainer.h"

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "io/error.h"
#include "tests/testing.h"
#include "train/train_depth.h"

namespace hsdslam::train {
namespace {

namespace fs = std::filesystem;
constexpr int kH = 32, kW = 64;
constexpr double kF = 40.0, kPlaneZ = 4.0, kStep = 0.1;  // 1 pixel of motion per frame

// A textured fronto-parallel plane at z = 4 m seen by a camera moving along x.
SequenceFrames PlaneSequence(int frames) {
  SequenceFrames s;
  s.root = "plane";
  s.K << kF, 0, kW / 2.0, 0, kF, kH / 2.0, 0, 0, 1;
  for (int k = 0; k < frames; ++k) {
    cv::Mat img(kH, kW, CV_8UC3);
    for (int v = 0; v < kH; ++v) {
      for (int u = 0; u < kW; ++u) {
        const double x = kStep * k + (u - kW / 2.0) * kPlaneZ / kF;
        const double y = (v - kH / 2.0) * kPlaneZ / kF;
        const double g =
            127 + 50 * std::sin(7.1 * x) * std::cos(5.3 * y) + 40 * std::sin(13.7 * x + 3 * y);
        img.at<cv::Vec3b>(v, u) =
            cv::Vec3b(cv::saturate_cast<uint8_t>(g), cv::saturate_cast<uint8_t>(255 - g),
                      cv::saturate_cast<uint8_t>(g / 2 + 60));
      }
    }
    s.images.push_back(img);
    s.depths.push_back(cv::Mat(kH, kW, CV_32F, cv::Scalar(kPlaneZ)));
    s.T_world_cam.emplace_back(geometry::SO3(), geometry::Vec3(kStep * k, 0, 0));
  }
  return s;
}

TrainOptions SmallOptions() {
  TrainOptions o;
  o.height = kH;
  o.width = kW;
  o.batch = 2;
  o.epochs = 100;
  o.learning_rate = 3e-3;
  o.seed = 5;
  o.threads = 1;
  o.loss.supervised = 1.0;
  return o;
}

class TrainerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    torch::set_num_threads(1);
    AddSequence(data_, PlaneSequence(6));
  }
  TripletData data_;
};

TEST_F(TrainerTest, TinyOverfitRunLowersTheLoss) {
  Trainer trainer(SmallOptions(), data_);
  EXPECT_EQ(trainer.StepsPerEpoch(), 2);  // 4 triplets, batch 2
  const cv::Mat& image = data_.sequences[0].images[2];
  cv::Mat rgb;
  cv::cvtColor(image, rgb, cv::COLOR_BGR2RGB);
  rgb.convertTo(rgb, CV_32FC3, 1.0 / 255);
  const auto input = torch::from_blob(rgb.data, {1, kH, kW, 3}).permute({0, 3, 1, 2}).clone();
  auto log_error = [&] {
    return (torch::log(trainer.PredictDepth(input) / kPlaneZ)).abs().mean().item<double>();
  };
  const double error_before = log_error();
  const StepReport first = trainer.Step();
  EXPECT_TRUE(first.terms.count("photo") && first.terms.count("smooth") &&
              first.terms.count("superv"));
  StepReport last;
  for (int i = 0; i < 40; ++i) last = trainer.Step();
  EXPECT_TRUE(std::isfinite(last.total));
  EXPECT_LT(last.total, 0.6 * first.total) << first.total << " -> " << last.total;
  // The prediction moved towards the plane's depth.
  EXPECT_LT(log_error(), 0.7 * error_before);
}

// Photometric loss alone (known poses): the textured plane's depth is recovered from the motion.
TEST_F(TrainerTest, SelfSupervisedRunFindsThePlaneDepth) {
  TrainOptions o = SmallOptions();
  o.loss.supervised = 0.0;
  Trainer trainer(o, data_);
  const cv::Mat& image = data_.sequences[0].images[2];
  cv::Mat rgb;
  cv::cvtColor(image, rgb, cv::COLOR_BGR2RGB);
  rgb.convertTo(rgb, CV_32FC3, 1.0 / 255);
  const auto input = torch::from_blob(rgb.data, {1, kH, kW, 3}).permute({0, 3, 1, 2}).clone();
  auto log_error = [&] {
    const auto d = trainer.PredictDepth(input).slice(2, 4, kH - 4).slice(3, 8, kW - 8);
    return torch::log(d / kPlaneZ).abs().median().item<double>();
  };
  const double before = log_error();
  for (int i = 0; i < 60; ++i) trainer.Step();
  const double after = log_error();
  std::fprintf(stderr, "median |log(d / z)| %.3f -> %.3f\n", before, after);
  EXPECT_LT(after, 0.5 * before);
}

TEST_F(TrainerTest, PoseNetworkAndAllTermsGiveFiniteLosses) {
  TrainOptions o = SmallOptions();
  o.pose = PoseSource::kNetwork;
  o.loss.consistency = 0.1;
  o.loss.feature_metric = 1e-3;
  Trainer trainer(o, data_);
  for (int i = 0; i < 2; ++i) {
    const StepReport r = trainer.Step();
    EXPECT_TRUE(std::isfinite(r.total));
    for (const auto& [name, value] : r.terms) EXPECT_TRUE(std::isfinite(value)) << name;
    EXPECT_TRUE(r.terms.count("consist") && r.terms.count("fm") && r.terms.count("fm_dis"));
  }
}

TEST_F(TrainerTest, ResumeGivesTheWeightsOfAnUninterruptedRun) {
  const fs::path dir = hsdslam::testing::TempDir("resume");
  Trainer straight(SmallOptions(), data_);
  for (int i = 0; i < 5; ++i) straight.Step();
  {
    Trainer first(SmallOptions(), data_);
    for (int i = 0; i < 3; ++i) first.Step();
    first.SaveCheckpoint(dir / "ck.pt");
  }
  Trainer resumed(SmallOptions(), data_);
  resumed.LoadCheckpoint(dir / "ck.pt");
  EXPECT_EQ(resumed.StepsDone(), 3);
  for (int i = 0; i < 2; ++i) resumed.Step();
  const auto a = straight.depth_net()->parameters(), b = resumed.depth_net()->parameters();
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) EXPECT_TRUE(torch::equal(a[i], b[i])) << i;
}

TEST_F(TrainerTest, CorruptCheckpointNamesTheFile) {
  const fs::path file = hsdslam::testing::TempDir("corrupt") / "checkpoint.pt";
  std::ofstream(file) << "not a checkpoint";
  Trainer trainer(SmallOptions(), data_);
  try {
    trainer.LoadCheckpoint(file);
    FAIL() << "no error";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find(file.string()), std::string::npos) << e.what();
  }
  EXPECT_THROW(trainer.LoadCheckpoint(file.parent_path() / "missing.pt"), io::IoError);
}

TEST_F(TrainerTest, BadDataAndOptionsAreRejected) {
  TrainOptions o = SmallOptions();
  o.width = 50;  // not a multiple of 32
  EXPECT_THROW(Trainer(o, data_), std::invalid_argument);
  o = SmallOptions();
  o.width = 96;  // frames are 64 wide
  try {
    Trainer t(o, data_);
    FAIL() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("plane"), std::string::npos) << e.what();
  }
  o = SmallOptions();
  o.loss.scale_bias = 1.0;
  o.loss.scale_bias_range = 0.0;
  EXPECT_THROW(Trainer(o, data_), std::invalid_argument);
  o.loss.scale_bias = -1.0;
  o.loss.scale_bias_range = 40.0;
  EXPECT_THROW(Trainer(o, data_), std::invalid_argument);
  TripletData no_poses;
  SequenceFrames s = PlaneSequence(4);
  s.T_world_cam.clear();
  AddSequence(no_poses, s);
  EXPECT_THROW(Trainer(SmallOptions(), no_poses), std::invalid_argument);
  TripletData no_depth;
  SequenceFrames d = PlaneSequence(4);
  d.depths.clear();
  AddSequence(no_depth, d);
  o = SmallOptions();
  o.loss.supervised = 0.0;
  o.loss.scale_bias = 1.0;
  try {
    Trainer t(o, no_depth);
    FAIL() << "no error";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("scale-bias"), std::string::npos) << e.what();
  }
}

// A KITTI odometry folder with colour images only: no poses, no depth.
fs::path WriteKittiWithoutPoses(const fs::path& root) {
  const fs::path seq = root / "sequences" / "00";
  fs::create_directories(seq / "image_2");
  const SequenceFrames frames = PlaneSequence(4);
  for (size_t i = 0; i < frames.images.size(); ++i) {
    const std::string stem = std::to_string(i);
    const std::string name = std::string(6 - stem.size(), '0') + stem + ".png";
    cv::imwrite((seq / "image_2" / name).string(), frames.images[i]);
  }
  std::ofstream calib(seq / "calib.txt");
  for (int c = 0; c < 4; ++c) {
    calib << "P" << c << ": 40 0 32 0 0 40 16 0 0 0 1 0\n";
  }
  return seq;
}

TEST(TripletsTest, SequenceWithoutPosesOrDepthNamesIt) {
  const fs::path seq = WriteKittiWithoutPoses(hsdslam::testing::TempDir("kitti"));
  TripletDataOptions o;
  o.sequences = {seq};
  o.height = kH;
  o.width = kW;
  const TripletData data = LoadTriplets(o);
  EXPECT_EQ(data.triplets.size(), 2u);
  o.need_poses = true;
  try {
    LoadTriplets(o);
    FAIL() << "no error";
  } catch (const io::IoError& e) {
    EXPECT_NE(std::string(e.what()).find("poses"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("00"), std::string::npos) << e.what();
  }
  o.need_poses = false;
  o.need_depth = true;
  EXPECT_THROW(LoadTriplets(o), io::IoError);
}

TEST(TrainDepthJobTest, WritesCheckpointCurveAndModelAndResumes) {
  torch::set_num_threads(1);
  const fs::path root = hsdslam::testing::TempDir("job");
  TrainDepthJob job;
  job.data = {WriteKittiWithoutPoses(root / "data")};
  job.out = root / "out";
  job.height = kH;
  job.width = kW;
  job.pose_network = true;
  job.max_steps = 3;
  job.epochs = 5;
  job.batch = 1;
  job.threads = 1;
  const TrainDepthResult r = RunTrainDepth(job, [](const std::string&) {}, {});
  EXPECT_EQ(r.steps, 3);
  EXPECT_TRUE(fs::is_regular_file(r.checkpoint));
  EXPECT_FALSE(cv::imread(r.loss_curve.string()).empty());
  EXPECT_GT(fs::file_size(r.onnx), 1000u);
  job.max_steps = 5;
  job.resume = true;
  EXPECT_EQ(RunTrainDepth(job, [](const std::string&) {}, {}).steps, 5);
  std::ifstream log(job.out / "loss.csv");
  int lines = 0;
  for (std::string line; std::getline(log, line);) ++lines;
  EXPECT_EQ(lines, 6);  // header + 5 steps
}

}  // namespace
}  // namespace hsdslam::train
