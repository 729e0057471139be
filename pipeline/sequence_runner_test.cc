#include "pipeline/sequence_runner.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <any>
#include <chrono>
#include <cmath>
#include <fstream>
#include <limits>
#include <mutex>
#include <set>
#include <sstream>
#include <thread>

#include "io/error.h"
#include "io/trajectory.h"
#include "tests/testing.h"

namespace hsdslam::pipeline {
namespace {

namespace fs = std::filesystem;

geometry::SE3 PoseAt(size_t i) {
  return geometry::SE3(geometry::SO3(), geometry::Vec3(0.5 * static_cast<double>(i), 0, 0));
}

// A sequence in memory: 8x6 grey frames at 10 Hz moving along x; `unreadable` frames throw as a
// reader does for an undecodable image.
class FakeSequence : public io::Sequence {
 public:
  FakeSequence(size_t n, std::set<size_t> unreadable) : n_(n), unreadable_(std::move(unreadable)) {}
  std::string Format() const override { return "fake"; }
  fs::path Root() const override { return "/fake"; }
  size_t NumFrames() const override { return n_; }
  io::Frame LoadFrame(size_t i) const override {
    if (unreadable_.count(i) > 0) throw io::IoError("/fake/" + FrameName(i) + ".png", "corrupt");
    io::Frame f;
    f.index = i;
    f.timestamp = Timestamp(i);
    f.name = FrameName(i);
    f.gray = cv::Mat(6, 8, CV_8UC1, cv::Scalar(100));
    return f;
  }
  double Timestamp(size_t i) const override { return 0.1 * static_cast<double>(i); }
  std::string FrameName(size_t i) const override { return std::to_string(i); }
  geometry::PinholeCamera Camera() const override {
    return geometry::PinholeCamera(8, 6, 8, 8, 4, 3);
  }
  double RateHz() const override { return 10; }
  std::vector<io::Channel> Channels() const override { return {io::Channel::kGroundTruth}; }
  std::optional<geometry::SE3> GroundTruth(size_t i) const override { return PoseAt(i); }

 private:
  size_t n_;
  std::set<size_t> unreadable_;
};

// Depth with faults on chosen frames: a missing file, the wrong size, NaN/inf values.
class FaultyDepth : public depth::DepthSource {
 public:
  std::set<size_t> missing, wrong_size, non_finite;
  std::string Name() const override { return "faulty"; }
  void CheckSequence(const io::Sequence&) const override {}
  io::DepthNoiseModel Noise(const io::Sequence&) const override {
    return io::DepthNoiseModel::Constant(0.01);
  }
  depth::DepthMap ComputeFrame(const io::Sequence&, const io::Frame& f) override {
    if (missing.count(f.index) > 0) throw io::IoError("/fake/depth.png", "no such file");
    depth::DepthMap m;
    m.depth = wrong_size.count(f.index) > 0 ? cv::Mat(3, 4, CV_32FC1, cv::Scalar(2.0f))
                                            : cv::Mat(6, 8, CV_32FC1, cv::Scalar(2.0f));
    if (non_finite.count(f.index) > 0) {
      m.depth.at<float>(0, 0) = std::numeric_limits<float>::quiet_NaN();
      m.depth.at<float>(1, 1) = std::numeric_limits<float>::infinity();
      m.depth.at<float>(2, 2) = -1.0f;
    }
    return m;
  }
};

// A system that reports what it saw: ground-truth poses, `lost` frames lost (but with a pose, as
// a tracker carries one through), and frame `slow` taking 1000 ms by its own account.
class FakeSystem : public SlamSystem {
 public:
  std::set<size_t> lost;
  size_t slow = 1000;
  std::atomic<bool>* stop_after = nullptr;  // set after frame `stop_frame`
  size_t stop_frame = 0;
  std::vector<size_t> seen;
  std::vector<bool> depth_ok;  // the depth it got was usable (size matched, all finite)
  bool finished = false;

  std::vector<std::string> Columns() const override { return {"depth_px"}; }
  FrameReport Process(const io::Frame& frame, const cv::Mat& depth) override {
    seen.push_back(frame.index);
    depth_ok.push_back(!depth.empty() && cv::checkRange(depth, true, nullptr, 0.0, 1e9));
    FrameReport r;
    r.status = lost.count(frame.index) > 0 ? FrameStatus::kLost : FrameStatus::kTracked;
    r.T_world_cam = PoseAt(frame.index);
    r.process_ms = frame.index == slow ? 1000.0 : 1.0;
    r.columns = {std::to_string(depth.empty() ? 0 : cv::countNonZero(depth))};
    if (stop_after != nullptr && frame.index == stop_frame) stop_after->store(true);
    return r;
  }
  void Finish() override { finished = true; }
  std::vector<FinalPose> FinalTrajectory() const override {
    std::vector<FinalPose> out;
    for (size_t i : seen)
      out.push_back({i, 0.1 * static_cast<double>(i), PoseAt(i), lost.count(i) > 0});
    return out;
  }
  void WriteOutputs(const fs::path& out, nlohmann::json* summary) const override {
    (*summary)["system"] = "fake";
    std::ofstream(out / "fake.txt") << seen.size() << "\n";
  }
};

std::vector<std::string> Lines(const fs::path& file) {
  std::ifstream in(file);
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  return lines;
}

nlohmann::json ReadJson(const fs::path& file) {
  std::ifstream in(file);
  return nlohmann::json::parse(in);
}

SequenceRunnerOptions Options(const fs::path& out) {
  SequenceRunnerOptions o;
  o.out = out;
  o.progress = false;
  return o;
}

TEST(FrameStatus, Names) {
  EXPECT_EQ(FrameStatusName(FrameStatus::kTracked), "tracked");
  EXPECT_EQ(FrameStatusName(FrameStatus::kRelocalised), "relocalised");
  EXPECT_EQ(FrameStatusName(FrameStatus::kLost), "lost");
  EXPECT_EQ(FrameStatusName(FrameStatus::kSkipped), "skipped");
  EXPECT_EQ(FrameStatusName(FrameStatus::kDenseOnly), "dense-only");
}

TEST(SequenceRunner, LostFramesAreCountedLeftOutOfTumAndAte) {
  const fs::path out = testing::TempDir("out");
  FakeSequence seq(10, {});
  FaultyDepth depth;
  FakeSystem system;
  system.lost = {3, 4};
  system.slow = 6;
  const nlohmann::json s = SequenceRunner(seq, depth, Options(out)).Run(system);
  EXPECT_TRUE(system.finished);
  EXPECT_EQ(s, ReadJson(out / "summary.json"));
  EXPECT_FALSE(s["interrupted"].get<bool>());
  EXPECT_EQ(s["frames"].get<int>(), 10);
  EXPECT_EQ(s["frames_lost"].get<int>(), 2);
  EXPECT_EQ(s["frames_with_pose"].get<int>(), 8);
  EXPECT_EQ(s["frame_status"]["tracked"].get<int>(), 8);
  EXPECT_EQ(s["ate_pairs"].get<int>(), 8);  // the lost frames are not evaluated
  EXPECT_NEAR(s["ate_se3_rmse_m"].get<double>(), 0.0, 1e-9);
  EXPECT_EQ(s["system"].get<std::string>(), "fake");
  // The slowest frame by the system's own account, and a median of the ordinary ones.
  EXPECT_EQ(s["latency"]["max_frame"].get<int>(), 6);
  EXPECT_GE(s["latency"]["max_ms"].get<double>(), 1000.0);
  EXPECT_LT(s["latency"]["median_ms"].get<double>(), 1000.0);
  EXPECT_GE(s["latency"]["p99_ms"].get<double>(), s["latency"]["median_ms"].get<double>());

  const io::Trajectory tum = io::ReadTumTrajectory(out / "trajectory.tum");
  ASSERT_EQ(tum.size(), 8u);
  for (double t : tum.stamps) {
    EXPECT_NE(std::lround(t * 10), 3);
    EXPECT_NE(std::lround(t * 10), 4);
  }
  EXPECT_EQ(io::ReadTumTrajectory(out / "trajectory_online.tum").size(), 8u);
  EXPECT_EQ(Lines(out / "trajectory.kitti").size(), 10u);  // one line per frame
  const std::vector<std::string> csv = Lines(out / "frames.csv");
  ASSERT_EQ(csv.size(), 11u);
  EXPECT_EQ(csv[0].rfind("frame,timestamp,status,", 0), 0u);
  EXPECT_NE(csv[0].find(",depth_px"), std::string::npos);
  EXPECT_NE(csv[4].find(",lost,"), std::string::npos);
  EXPECT_TRUE(fs::exists(out / "fake.txt"));
}

TEST(SequenceRunner, UnreadableFramesAndBadDepthDoNotEndTheRun) {
  const fs::path out = testing::TempDir("out");
  FakeSequence seq(8, {2, 5});
  FaultyDepth depth;
  depth.missing = {1};
  depth.wrong_size = {3};
  depth.non_finite = {4};
  FakeSystem system;
  const nlohmann::json s = SequenceRunner(seq, depth, Options(out)).Run(system);
  EXPECT_EQ(system.seen, (std::vector<size_t>{0, 1, 3, 4, 6, 7}));
  // Missing and wrong-size depth arrive as no depth; NaN/inf/negative values as 0.
  EXPECT_EQ(system.depth_ok, (std::vector<bool>{true, false, false, true, true, true}));
  EXPECT_EQ(s["frames_skipped"].get<int>(), 2);
  EXPECT_EQ(s["frame_status"]["skipped"].get<int>(), 2);
  EXPECT_EQ(s["warnings"]["unreadable"].get<int>(), 2);
  EXPECT_EQ(s["warnings"]["depth"].get<int>(), 3);
  const std::vector<std::string> csv = Lines(out / "frames.csv");
  ASSERT_EQ(csv.size(), 9u);
  EXPECT_NE(csv[3].find(",skipped,"), std::string::npos);
  EXPECT_EQ(csv[5].substr(csv[5].rfind(',') + 1), "45");  // 48 pixels, 3 bad ones dropped
  EXPECT_EQ(io::ReadTumTrajectory(out / "trajectory.tum").size(), 6u);
  // KITTI: a line per frame; an unreadable frame repeats the previous pose.
  const std::vector<std::string> kitti = Lines(out / "trajectory.kitti");
  ASSERT_EQ(kitti.size(), 8u);
  EXPECT_EQ(kitti[2], kitti[1]);
}

TEST(SequenceRunner, AStopRequestFinishesTheFrameAndWritesEveryOutput) {
  const fs::path out = testing::TempDir("out");
  FakeSequence seq(20, {});
  FaultyDepth depth;
  FakeSystem system;
  std::atomic<bool> stop{false};
  system.stop_after = &stop;
  system.stop_frame = 6;
  SequenceRunnerOptions options = Options(out);
  options.first = 2;
  const nlohmann::json s = SequenceRunner(seq, depth, options).Run(system, &stop);
  EXPECT_TRUE(system.finished);
  EXPECT_TRUE(s["interrupted"].get<bool>());
  EXPECT_EQ(s["frames"].get<int>(), 18);
  EXPECT_EQ(s["frames_processed"].get<int>(), 5);  // frames 2..6
  EXPECT_EQ(Lines(out / "frames.csv").size(), 6u);
  EXPECT_EQ(Lines(out / "trajectory.kitti").size(), 5u);
  EXPECT_EQ(io::ReadTumTrajectory(out / "trajectory.tum").size(), 5u);
  EXPECT_TRUE(ReadJson(out / "summary.json")["interrupted"].get<bool>());
}

TEST(SequenceRunner, CallsTheRefreshHookEveryNFramesWithTheRowsWritten) {
  const fs::path out = testing::TempDir("out");
  FakeSequence seq(10, {});
  FaultyDepth depth;
  FakeSystem system;
  SequenceRunnerOptions options = Options(out);
  options.refresh_every = 4;
  std::vector<size_t> calls;
  std::vector<size_t> rows;  // frames.csv rows (header included) seen by each call
  options.on_refresh = [&](size_t done) {
    calls.push_back(done);
    rows.push_back(Lines(out / "frames.csv").size());
  };
  SequenceRunner(seq, depth, options).Run(system);
  EXPECT_EQ(calls, (std::vector<size_t>{4, 8}));
  EXPECT_EQ(rows, (std::vector<size_t>{5, 9}));
}

// Records the order of its calls and how many ran at once.
class CountingDepth : public FaultyDepth {
 public:
  std::vector<size_t> order;
  int most_at_once = 0;
  depth::DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& f) override {
    const int now = ++in_flight_;
    most_at_once = std::max(most_at_once, now);
    std::this_thread::sleep_for(std::chrono::milliseconds(2));  // a load the system can overlap
    order.push_back(f.index);
    struct Leave {
      std::atomic<int>& n;
      ~Leave() { --n; }
    } leave{in_flight_};  // also when the base throws (a missing file)
    return FaultyDepth::ComputeFrame(seq, f);
  }

 private:
  std::atomic<int> in_flight_{0};
};

TEST(SequenceRunner, PrefetchingTheNextFrameChangesNoOutput) {
  std::vector<std::vector<std::string>> rows;
  for (const bool prefetch : {false, true}) {
    const fs::path out = testing::TempDir(prefetch ? "ahead" : "inline");
    FakeSequence seq(12, {5});
    CountingDepth depth;
    depth.missing = {2};
    depth.non_finite = {7};
    FakeSystem system;
    SequenceRunnerOptions options = Options(out);
    options.prefetch = prefetch;
    const nlohmann::json s = SequenceRunner(seq, depth, options).Run(system);
    EXPECT_EQ(depth.order, (std::vector<size_t>{0, 1, 2, 3, 4, 6, 7, 8, 9, 10, 11}));
    EXPECT_EQ(depth.most_at_once, 1);
    EXPECT_EQ(system.depth_ok.size(), 11u);
    EXPECT_EQ(s["warnings"]["depth"].get<int>(), 2);
    EXPECT_EQ(s["warnings"]["unreadable"].get<int>(), 1);
    std::vector<std::string> frames;
    for (const std::string& l : Lines(out / "frames.csv")) {  // the 4 timing columns left out
      std::vector<std::string> cells;
      std::stringstream row(l);
      for (std::string c; std::getline(row, c, ',');) cells.push_back(c);
      cells.erase(cells.begin() + 3, cells.begin() + std::min<std::ptrdiff_t>(7, cells.size()));
      std::string joined;
      for (const std::string& c : cells) joined += c + ",";
      frames.push_back(joined);
    }
    rows.push_back(frames);
  }
  EXPECT_EQ(rows[0], rows[1]);
}

// Prepares each frame (fails on `bad`), and records what Process got.
class PreparingSystem : public FakeSystem {
 public:
  std::set<size_t> bad;
  mutable std::mutex mutex;
  mutable std::vector<size_t> prepared_order;
  std::vector<size_t> got_prepared, got_plain;

  std::any Prepare(const io::Frame& frame, const cv::Mat& /*depth*/) const override {
    std::lock_guard<std::mutex> lock(mutex);
    prepared_order.push_back(frame.index);
    if (bad.count(frame.index) > 0) throw std::invalid_argument("bad frame");
    return frame.index * 10;
  }
  FrameReport ProcessPrepared(const io::Frame& frame, const cv::Mat& depth,
                              std::any prepared) override {
    EXPECT_EQ(std::any_cast<size_t>(prepared), frame.index * 10);
    got_prepared.push_back(frame.index);
    return FakeSystem::Process(frame, depth);
  }
  FrameReport Process(const io::Frame& frame, const cv::Mat& depth) override {
    got_plain.push_back(frame.index);
    return FakeSystem::Process(frame, depth);
  }
};

TEST(SequenceRunner, PreparedWorkReachesItsFrameInOrder) {
  for (const bool prefetch : {false, true}) {
    FakeSequence seq(10, {4});  // frame 4 is unreadable: never prepared nor processed
    CountingDepth depth;
    PreparingSystem system;
    system.bad = {6};  // Prepare throws: Process does the whole frame
    SequenceRunnerOptions options = Options(testing::TempDir(prefetch ? "ahead" : "inline"));
    options.prefetch = prefetch;
    SequenceRunner(seq, depth, options).Run(system);
    EXPECT_EQ(system.prepared_order, (std::vector<size_t>{0, 1, 2, 3, 5, 6, 7, 8, 9}));
    EXPECT_EQ(system.got_prepared, (std::vector<size_t>{0, 1, 2, 3, 5, 7, 8, 9}));
    EXPECT_EQ(system.got_plain, (std::vector<size_t>{6}));
  }
}

TEST(SequenceRunner, RejectsABadRange) {
  const fs::path out = testing::TempDir("out");
  FakeSequence seq(5, {});
  FaultyDepth depth;
  FakeSystem system;
  SequenceRunnerOptions options = Options(out);
  options.first = 5;
  EXPECT_THROW(SequenceRunner(seq, depth, options).Run(system), std::invalid_argument);
  FakeSequence empty(0, {});
  EXPECT_THROW(SequenceRunner(empty, depth, Options(out)).Run(system), io::IoError);
  EXPECT_THROW(SequenceRunner(seq, depth, SequenceRunnerOptions{}), std::invalid_argument);
}

TEST(SanitiseDepth, KeepsGoodDepthUntouched) {
  std::vector<std::string> warnings;
  const cv::Mat d(6, 8, CV_32FC1, cv::Scalar(1.5f));
  const cv::Mat out = SanitiseDepth(d, d.size(), &warnings);
  EXPECT_EQ(out.data, d.data);  // no copy
  EXPECT_TRUE(warnings.empty());
  EXPECT_TRUE(SanitiseDepth(cv::Mat(), d.size(), &warnings).empty());
  EXPECT_TRUE(SanitiseDepth(cv::Mat(6, 8, CV_16UC1), d.size(), &warnings).empty());
  EXPECT_EQ(warnings.size(), 1u);
}

}  // namespace
}  // namespace hsdslam::pipeline
