#include "io/tum_rgbd.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/imgproc.hpp>

#include "io/depth_image.h"
#include "io/error.h"
#include "io/trajectory.h"

namespace hsdslam::io {

namespace {

namespace fs = std::filesystem;
using geometry::SE3;

constexpr double kAssociationBound = 0.02;  // seconds; the TUM tools' usual bound
// Motion-capture ground truth comes at ~100 Hz; a wider gap is a tracking dropout, across which
// interpolation would invent poses.
constexpr double kMaxInterpolationGap = 0.1;
constexpr double kDepthFactor = 5000.0;
constexpr int kWidth = 640;
constexpr int kHeight = 480;

struct ListEntry {
  double stamp = 0.0;
  fs::path file;
};

bool ParseDouble(const std::string& token, double* value) {
  const char* end = token.data() + token.size();
  const auto [ptr, ec] = std::from_chars(token.data(), end, *value);
  return ec == std::errc() && ptr == end && std::isfinite(*value);
}

// "timestamp filename" lines; '#' starts a comment line.
std::vector<ListEntry> ReadList(const fs::path& list, const fs::path& dir) {
  if (!fs::is_regular_file(list)) throw IoError(list, "file does not exist");
  std::ifstream in(list);
  if (!in) throw IoError(list, "cannot open for reading");
  std::vector<ListEntry> entries;
  std::string line;
  size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    std::istringstream ss(line);
    std::string stamp_token, name, extra;
    if (!(ss >> stamp_token) || stamp_token[0] == '#') continue;
    if (!(ss >> name)) throw IoError(list, line_no, "expected 'timestamp filename'");
    if (ss >> extra) throw IoError(list, line_no, "unexpected third field '" + extra + "'");
    ListEntry e;
    if (!ParseDouble(stamp_token, &e.stamp)) {
      throw IoError(list, line_no, "not a finite timestamp: '" + stamp_token + "'");
    }
    if (!entries.empty() && e.stamp < entries.back().stamp) {
      throw IoError(list, line_no, "timestamps go backwards");
    }
    e.file = dir / name;
    if (!fs::is_regular_file(e.file)) {
      throw IoError(list, line_no, "listed file does not exist: " + e.file.string());
    }
    entries.push_back(std::move(e));
  }
  return entries;
}

// Index of the stamp nearest to t in sorted `stamps`, if within `bound`.
std::optional<size_t> Nearest(const std::vector<double>& stamps, double t, double bound) {
  if (stamps.empty()) return std::nullopt;
  const size_t k = std::lower_bound(stamps.begin(), stamps.end(), t) - stamps.begin();
  size_t best = k < stamps.size() ? k : k - 1;
  if (k > 0 && k < stamps.size() && t - stamps[k - 1] < stamps[k] - t) best = k - 1;
  if (std::abs(stamps[best] - t) > bound) return std::nullopt;
  return best;
}

// Linear translation / slerp rotation between the bracketing ground-truth stamps (when they are
// close enough), else the nearest stamp within the association bound.
std::optional<SE3> GroundTruthAt(const Trajectory& gt, double t) {
  const auto& s = gt.stamps;
  if (s.empty()) return std::nullopt;
  const size_t k = std::lower_bound(s.begin(), s.end(), t) - s.begin();
  if (k < s.size() && s[k] == t) return gt.poses[k];
  if (k > 0 && k < s.size() && s[k] - s[k - 1] <= kMaxInterpolationGap) {
    const double alpha = (t - s[k - 1]) / (s[k] - s[k - 1]);
    return geometry::Interpolate(gt.poses[k - 1], gt.poses[k], alpha);
  }
  if (auto n = Nearest(s, t, kAssociationBound)) return gt.poses[*n];
  return std::nullopt;
}

struct TumFrame {
  double stamp = 0.0;
  fs::path color;
  fs::path depth;  // empty when no depth map is close enough in time
  std::optional<SE3> T_world_cam;
};

class TumRgbdSequence : public Sequence {
 public:
  explicit TumRgbdSequence(const fs::path& dir) : root_(dir) {
    const std::vector<ListEntry> rgb = ReadList(dir / "rgb.txt", dir);
    if (rgb.empty()) throw IoError(dir / "rgb.txt", "lists no colour images");

    std::vector<ListEntry> depth;
    if (fs::exists(dir / "depth.txt")) {
      depth = ReadList(dir / "depth.txt", dir);
    } else {
      notes_.push_back("no depth.txt: colour only");
    }
    std::vector<double> depth_stamps;
    for (const auto& d : depth) depth_stamps.push_back(d.stamp);

    Trajectory gt;
    if (fs::exists(dir / "groundtruth.txt")) {
      gt = ReadTumTrajectory(dir / "groundtruth.txt");
    } else {
      notes_.push_back("no groundtruth.txt: no ground truth");
    }

    size_t with_depth = 0, with_gt = 0;
    for (const auto& c : rgb) {
      TumFrame f;
      f.stamp = c.stamp;
      f.color = c.file;
      if (auto k = Nearest(depth_stamps, c.stamp, kAssociationBound)) {
        f.depth = depth[*k].file;
        ++with_depth;
      }
      f.T_world_cam = GroundTruthAt(gt, c.stamp);
      if (f.T_world_cam) ++with_gt;
      frames_.push_back(std::move(f));
    }
    if (!depth.empty() && with_depth < frames_.size()) {
      notes_.push_back(std::to_string(frames_.size() - with_depth) + " of " +
                       std::to_string(frames_.size()) +
                       " colour frames have no depth map within 0.02 s (left empty)");
    }
    if (!gt.empty() && with_gt < frames_.size()) {
      notes_.push_back(std::to_string(frames_.size() - with_gt) + " of " +
                       std::to_string(frames_.size()) + " colour frames have no ground truth");
    }
    channels_.push_back(Channel::kColor);
    if (with_depth > 0) channels_.push_back(Channel::kDepth);
    if (with_gt > 0) channels_.push_back(Channel::kGroundTruth);
    ChooseCamera(dir);
    if (with_gt > 0) {
      notes_.push_back("ground truth interpolated at the colour timestamps (slerp)");
    }
    if (with_depth > 0) notes_.push_back("depth is registered to colour; depth factor 5000");
  }

  std::string Format() const override { return "tum-rgbd"; }
  fs::path Root() const override { return root_; }
  size_t NumFrames() const override { return frames_.size(); }
  double Timestamp(size_t i) const override { return At(i).stamp; }
  std::string FrameName(size_t i) const override { return At(i).color.stem().string(); }
  geometry::PinholeCamera Camera() const override { return camera_; }
  double RateHz() const override { return 30.0; }
  std::vector<Channel> Channels() const override { return channels_; }
  std::optional<SE3> GroundTruth(size_t i) const override { return At(i).T_world_cam; }

  Frame LoadFrame(size_t i) const override {
    const TumFrame& f = At(i);
    Frame frame;
    frame.index = i;
    frame.timestamp = f.stamp;
    frame.name = f.color.stem().string();
    frame.color = ReadImage(f.color, /*color=*/true);
    CheckImageSize(frame.color, kWidth, kHeight, f.color, "image");
    cv::cvtColor(frame.color, frame.gray, cv::COLOR_BGR2GRAY);
    if (!f.depth.empty()) {
      frame.depth = ReadDepthPng(f.depth, kDepthFactor);
      CheckImageSize(frame.depth, kWidth, kHeight, f.depth, "depth map");
    }
    frame.T_world_cam = f.T_world_cam;
    return frame;
  }

 private:
  const TumFrame& At(size_t i) const {
    if (i >= frames_.size()) {
      throw std::out_of_range("frame " + std::to_string(i) + " of a sequence with " +
                              std::to_string(frames_.size()) + " frames");
    }
    return frames_[i];
  }

  // The published calibrations of the three Freiburg Kinects; the distortion is that of the colour
  // camera (TUM's depth is registered to it).
  void ChooseCamera(const fs::path& dir) {
    fs::path norm = fs::absolute(dir).lexically_normal();
    std::string name = norm.filename().string();
    if (name.empty()) name = norm.parent_path().filename().string();
    if (name.find("freiburg1") != std::string::npos) {
      camera_ = geometry::PinholeCamera(kWidth, kHeight, 517.306, 516.469, 318.643, 255.314,
                                        {0.2624, -0.9531, -0.0054, 0.0026, 1.1633});
      notes_.push_back("intrinsics: freiburg1 (from the folder name)");
    } else if (name.find("freiburg2") != std::string::npos) {
      camera_ = geometry::PinholeCamera(kWidth, kHeight, 520.908, 521.007, 325.141, 249.702,
                                        {0.2312, -0.7849, -0.0033, -0.0001, 0.9172});
      notes_.push_back("intrinsics: freiburg2 (from the folder name)");
    } else if (name.find("freiburg3") != std::string::npos) {
      camera_ = geometry::PinholeCamera(kWidth, kHeight, 535.4, 539.2, 320.1, 247.6);
      notes_.push_back("intrinsics: freiburg3 (from the folder name)");
    } else {
      // TUM's default for unknown Kinects (the ROS defaults).
      camera_ = geometry::PinholeCamera(kWidth, kHeight, 525.0, 525.0, 319.5, 239.5);
      notes_.push_back("folder name has no freiburg1/2/3: default intrinsics 525/525/319.5/239.5");
    }
  }

  fs::path root_;
  std::vector<TumFrame> frames_;
  std::vector<Channel> channels_;
  geometry::PinholeCamera camera_;
};

}  // namespace

bool LooksLikeTumRgbd(const std::filesystem::path& dir) {
  std::error_code ec;
  return fs::is_directory(dir, ec) && fs::is_regular_file(dir / "rgb.txt", ec);
}

std::unique_ptr<Sequence> OpenTumRgbd(const std::filesystem::path& dir) {
  if (!fs::is_directory(dir)) throw IoError(dir, "TUM RGB-D folder does not exist");
  return std::make_unique<TumRgbdSequence>(dir);
}

}  // namespace hsdslam::io
