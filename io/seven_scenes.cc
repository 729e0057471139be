#include "io/seven_scenes.h"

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

namespace hsdslam::io {

namespace {

namespace fs = std::filesystem;
using geometry::Mat3;
using geometry::Mat4;
using geometry::SE3;

constexpr double kRate = 30.0;
constexpr double kDepthScale = 1000.0;  // millimetres
constexpr uint16_t kNoDepth = 65535;
constexpr int kWidth = 640;
constexpr int kHeight = 480;
// The KinectFusion poses have determinants of 0.9995-0.9999; a tolerance of 0.02 accepts those and
// rejects anything that is not a rotation at all (a scaled or sheared matrix).
constexpr double kRotationTolerance = 0.02;

bool ParseDouble(const std::string& token, double* value) {
  const char* end = token.data() + token.size();
  const auto [ptr, ec] = std::from_chars(token.data(), end, *value);
  return ec == std::errc() && ptr == end;
}

// All whitespace-separated numbers of a small text file; errors name the line.
std::vector<double> ReadNumbers(const fs::path& file, size_t expected) {
  std::ifstream in(file);
  if (!in) throw IoError(file, "cannot open for reading");
  std::vector<double> values;
  std::string line, token;
  size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    std::istringstream ss(line);
    while (ss >> token) {
      double v = 0.0;
      if (!ParseDouble(token, &v)) throw IoError(file, line_no, "not a number: '" + token + "'");
      if (!std::isfinite(v)) throw IoError(file, line_no, "non-finite value '" + token + "'");
      if (values.size() == expected) {
        throw IoError(file, line_no, "more than " + std::to_string(expected) + " numbers");
      }
      values.push_back(v);
    }
  }
  if (values.size() != expected) {
    throw IoError(file, "expected " + std::to_string(expected) + " numbers, found " +
                            std::to_string(values.size()));
  }
  return values;
}

SE3 ReadPose(const fs::path& file) {
  const std::vector<double> v = ReadNumbers(file, 16);
  Mat4 T;
  for (int r = 0; r < 4; ++r) {
    for (int c = 0; c < 4; ++c) T(r, c) = v[4 * r + c];
  }
  if ((T.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() > 1e-6) {
    throw IoError(file, "last row of the 4x4 pose is not 0 0 0 1");
  }
  const Mat3 M = T.topLeftCorner<3, 3>();
  if (!geometry::IsRotation(M, kRotationTolerance)) {
    throw IoError(file, "rotation part is far from a rotation matrix (det " +
                            std::to_string(M.determinant()) + ")");
  }
  return SE3(geometry::SO3(geometry::NearestRotation(M)), T.topRightCorner<3, 1>());
}

geometry::PinholeCamera ReadIntrinsics(const fs::path& file) {
  const std::vector<double> v = ReadNumbers(file, 9);
  const double fx = v[0], skew = v[1], cx = v[2], fy = v[4], cy = v[5];
  if (skew != 0.0 || v[3] != 0.0 || v[6] != 0.0 || v[7] != 0.0 || v[8] != 1.0) {
    throw IoError(file, "not a pinhole matrix [fx 0 cx; 0 fy cy; 0 0 1]");
  }
  geometry::PinholeCamera cam(kWidth, kHeight, fx, fy, cx, cy);
  if (auto why = cam.Validate()) throw IoError(file, "unusable intrinsics: " + *why);
  return cam;
}

// "frame-000042.color.jpg" -> 42.
std::optional<size_t> ColorFrameNumber(const std::string& name) {
  const std::string prefix = "frame-";
  if (name.rfind(prefix, 0) != 0) return std::nullopt;
  const size_t dot = name.find('.', prefix.size());
  if (dot == std::string::npos) return std::nullopt;
  const std::string rest = name.substr(dot);
  if (rest != ".color.jpg" && rest != ".color.png") return std::nullopt;
  const std::string digits = name.substr(prefix.size(), dot - prefix.size());
  if (digits.empty() || digits.size() > 9) return std::nullopt;
  size_t number = 0;
  const auto [ptr, ec] = std::from_chars(digits.data(), digits.data() + digits.size(), number);
  if (ec != std::errc() || ptr != digits.data() + digits.size()) return std::nullopt;
  return number;
}

struct SceneFrame {
  size_t number = 0;
  fs::path color;
  fs::path depth;  // empty when absent
  std::optional<SE3> T_world_cam;
};

class SevenScenesSequence : public Sequence {
 public:
  explicit SevenScenesSequence(const fs::path& dir) : root_(dir) {
    std::error_code ec;
    for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
      const auto number = ColorFrameNumber(it->path().filename().string());
      if (!number || !it->is_regular_file(ec)) continue;
      SceneFrame f;
      f.number = *number;
      f.color = it->path();
      frames_.push_back(std::move(f));
    }
    if (ec) throw IoError(dir, "cannot list the folder: " + ec.message());
    if (frames_.empty()) throw IoError(dir, "no frame-XXXXXX.color.jpg|png files");
    // Directory order is unspecified; a jpg and a png of one frame keep the jpg.
    std::sort(frames_.begin(), frames_.end(), [](const SceneFrame& a, const SceneFrame& b) {
      return a.number != b.number ? a.number < b.number
                                  : a.color.extension() == ".jpg" && b.color.extension() != ".jpg";
    });
    frames_.erase(std::unique(frames_.begin(), frames_.end(),
                              [](const SceneFrame& a, const SceneFrame& b) {
                                return a.number == b.number;
                              }),
                  frames_.end());

    size_t with_depth = 0, with_pose = 0;
    for (SceneFrame& f : frames_) {
      const std::string name = f.color.filename().string();
      const std::string stem = name.substr(0, name.find('.'));
      const fs::path depth = dir / (stem + ".depth.png");
      const fs::path pose = dir / (stem + ".pose.txt");
      if (fs::is_regular_file(depth)) {
        f.depth = depth;
        ++with_depth;
      }
      if (fs::is_regular_file(pose)) {
        f.T_world_cam = ReadPose(pose);
        ++with_pose;
      }
    }
    const std::string of_n = " of " + std::to_string(frames_.size()) + " frames";
    if (with_depth > 0 && with_depth < frames_.size()) {
      notes_.push_back(std::to_string(frames_.size() - with_depth) + of_n + " have no depth.png");
    }
    if (with_pose > 0 && with_pose < frames_.size()) {
      notes_.push_back(std::to_string(frames_.size() - with_pose) + of_n + " have no pose.txt");
    }
    if (frames_.back().number + 1 != frames_.size()) {
      notes_.push_back("frame numbers are not consecutive from 0; timestamps = number / 30");
    }

    if (fs::exists(dir / "camera-intrinsics.txt")) {
      camera_ = ReadIntrinsics(dir / "camera-intrinsics.txt");
    } else {
      camera_ = geometry::PinholeCamera(kWidth, kHeight, 585.0, 585.0, 320.0, 240.0);
      notes_.push_back("no camera-intrinsics.txt: fx = fy = 585, cx = 320, cy = 240 assumed");
    }
    channels_.push_back(Channel::kColor);
    if (with_depth > 0) {
      channels_.push_back(Channel::kDepth);
      notes_.push_back("depth comes from the Kinect's depth camera and is not pixel-registered "
                       "to colour; millimetres, 0 and 65535 invalid");
    }
    if (with_pose > 0) {
      channels_.push_back(Channel::kGroundTruth);
      notes_.push_back("ground-truth rotations projected onto the nearest rotation (SVD)");
    }
  }

  std::string Format() const override { return "7scenes"; }
  fs::path Root() const override { return root_; }
  size_t NumFrames() const override { return frames_.size(); }
  double Timestamp(size_t i) const override { return static_cast<double>(At(i).number) / kRate; }
  std::string FrameName(size_t i) const override {
    const std::string name = At(i).color.filename().string();
    return name.substr(0, name.find('.'));
  }
  geometry::PinholeCamera Camera() const override { return camera_; }
  double RateHz() const override { return kRate; }
  std::vector<Channel> Channels() const override { return channels_; }
  std::optional<SE3> GroundTruth(size_t i) const override { return At(i).T_world_cam; }

  Frame LoadFrame(size_t i) const override {
    const SceneFrame& f = At(i);
    Frame frame;
    frame.index = i;
    frame.timestamp = Timestamp(i);
    frame.name = FrameName(i);
    frame.color = ReadImage(f.color, /*color=*/true);
    CheckImageSize(frame.color, kWidth, kHeight, f.color, "image");
    cv::cvtColor(frame.color, frame.gray, cv::COLOR_BGR2GRAY);
    if (!f.depth.empty()) {
      frame.depth = ReadDepthPng(f.depth, kDepthScale, kNoDepth);
      CheckImageSize(frame.depth, kWidth, kHeight, f.depth, "depth map");
    }
    frame.T_world_cam = f.T_world_cam;
    return frame;
  }

 private:
  const SceneFrame& At(size_t i) const {
    if (i >= frames_.size()) {
      throw std::out_of_range("frame " + std::to_string(i) + " of a sequence with " +
                              std::to_string(frames_.size()) + " frames");
    }
    return frames_[i];
  }

  fs::path root_;
  std::vector<SceneFrame> frames_;
  std::vector<Channel> channels_;
  geometry::PinholeCamera camera_;
};

}  // namespace

bool LooksLikeSevenScenes(const std::filesystem::path& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) return false;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (ColorFrameNumber(it->path().filename().string())) return true;
  }
  return false;
}

std::unique_ptr<Sequence> OpenSevenScenes(const std::filesystem::path& dir) {
  if (!fs::is_directory(dir)) throw IoError(dir, "7-Scenes folder does not exist");
  return std::make_unique<SevenScenesSequence>(dir);
}

}  // namespace hsdslam::io
