#include "io/kitti_odometry.h"

#include <Eigen/LU>
#include <algorithm>
#include <array>
#include <cmath>
#include <fstream>
#include <opencv2/imgproc.hpp>
#include <optional>
#include <sstream>
#include <stdexcept>

#include "io/depth_image.h"
#include "io/error.h"
#include "io/lidar.h"
#include "io/trajectory.h"

namespace hsdslam::io {

namespace fs = std::filesystem;
using geometry::Mat34;
using geometry::SE3;

namespace {

constexpr double kDefaultRateHz = 10.0;
constexpr double kKittiCameraHeightM = 1.65;
constexpr double kDepthPngScale = 256.0;

std::string Trim(const std::string& s) {
  const auto first = s.find_first_not_of(" \t\r\n");
  if (first == std::string::npos) return "";
  const auto last = s.find_last_not_of(" \t\r\n");
  return s.substr(first, last - first + 1);
}

std::ifstream OpenText(const fs::path& file) {
  std::error_code ec;
  if (!fs::exists(file, ec)) throw IoError(file, "file does not exist");
  if (fs::is_directory(file, ec)) throw IoError(file, "is a folder, not a file");
  std::ifstream in(file);
  if (!in) throw IoError(file, "cannot open for reading");
  return in;
}

Mat34 ToMat34(const std::vector<double>& v) {
  Mat34 M;
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 4; ++c) M(r, c) = v[static_cast<size_t>(4 * r + c)];
  }
  return M;
}

// calib.txt of one sequence: P0..P3 (any prefix of them) and the optional Tr (velodyne -> cam0).
struct OdometryCalib {
  std::array<std::optional<Mat34>, 4> P;
  std::array<size_t, 4> P_line{};
  std::optional<Mat34> Tr;
  size_t Tr_line = 0;
};

OdometryCalib ReadOdometryCalib(const fs::path& file) {
  std::ifstream in = OpenText(file);
  OdometryCalib calib;
  // Unlabelled files list the rows in this order.
  static const std::array<std::string, 5> kSlots = {"P0", "P1", "P2", "P3", "Tr"};
  std::string line;
  size_t line_no = 0;
  size_t unlabelled = 0;
  bool any_labelled = false;
  while (std::getline(in, line)) {
    ++line_no;
    std::string text = Trim(line);
    if (text.empty()) continue;
    std::string label;
    const auto colon = text.find(':');
    if (colon != std::string::npos) {
      label = Trim(text.substr(0, colon));
      text = text.substr(colon + 1);
      any_labelled = true;
    } else {
      if (unlabelled >= kSlots.size()) {
        throw IoError(file, line_no, "more than 5 unlabelled rows (P0 P1 P2 P3 Tr)");
      }
      label = kSlots[unlabelled++];
    }
    if (any_labelled && unlabelled > 0) {
      throw IoError(file, line_no, "mixes labelled ('P0:') and unlabelled rows");
    }
    const auto slot = std::find(kSlots.begin(), kSlots.end(), label);
    if (slot == kSlots.end()) continue;  // other rows (e.g. Tr_imu_velo) are not needed here
    const std::vector<double> v = ParseNumberList(text, file, line_no);
    if (v.size() != 12) {
      throw IoError(file, line_no,
                    "expected 12 numbers for " + label + ", found " + std::to_string(v.size()));
    }
    const auto idx = static_cast<size_t>(slot - kSlots.begin());
    if (idx < 4) {
      if (calib.P[idx]) throw IoError(file, line_no, label + " given twice");
      calib.P[idx] = ToMat34(v);
      calib.P_line[idx] = line_no;
    } else {
      if (calib.Tr) throw IoError(file, line_no, "Tr given twice");
      calib.Tr = ToMat34(v);
      calib.Tr_line = line_no;
    }
  }
  if (!calib.P[0]) throw IoError(file, "no P0 row");
  return calib;
}

std::vector<double> ReadTimes(const fs::path& file) {
  std::ifstream in = OpenText(file);
  std::vector<double> stamps;
  std::string line;
  size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (Trim(line).empty()) continue;
    const std::vector<double> v = ParseNumberList(line, file, line_no);
    if (v.size() != 1) {
      throw IoError(file, line_no, "expected one timestamp, found " + std::to_string(v.size()));
    }
    if (!stamps.empty() && !(v[0] > stamps.back())) {
      throw IoError(file, line_no, "timestamps must increase");
    }
    stamps.push_back(v[0]);
  }
  return stamps;
}

double MedianSpacingRate(const std::vector<double>& stamps) {
  std::vector<double> dt;
  for (size_t i = 1; i < stamps.size(); ++i) dt.push_back(stamps[i] - stamps[i - 1]);
  if (dt.empty()) return kDefaultRateHz;
  std::nth_element(dt.begin(), dt.begin() + static_cast<std::ptrdiff_t>(dt.size() / 2), dt.end());
  return 1.0 / dt[dt.size() / 2];
}

bool IsDir(const fs::path& p) {
  std::error_code ec;
  return fs::is_directory(p, ec);
}

// Paths given with a trailing slash have an empty filename; the sequence name is needed.
fs::path Normalise(const fs::path& p) {
  fs::path n = fs::absolute(p).lexically_normal();
  if (n.filename().empty() && n.has_parent_path()) n = n.parent_path();
  return n;
}

void CheckSize(const cv::Mat& img, const geometry::PinholeCamera& cam, const fs::path& file,
               const std::string& what) {
  CheckImageSize(img, cam.width(), cam.height(), file, what);
}

class KittiOdometrySequence final : public Sequence {
 public:
  explicit KittiOdometrySequence(const fs::path& dir);

  std::string Format() const override { return "kitti-odometry"; }
  fs::path Root() const override { return dir_; }
  size_t NumFrames() const override { return names_.size(); }
  Frame LoadFrame(size_t i) const override { return LoadFrame(i, FrameRequest{}); }
  Frame LoadFrame(size_t i, const FrameRequest& request) const override;
  double Timestamp(size_t i) const override { return stamps_.at(CheckIndex(i)); }
  std::string FrameName(size_t i) const override { return names_.at(CheckIndex(i)); }
  geometry::PinholeCamera Camera() const override { return camera_; }
  double Baseline() const override { return baseline_; }
  double RateHz() const override { return rate_hz_; }
  std::vector<Channel> Channels() const override;
  std::optional<SE3> GroundTruth(size_t i) const override;
  std::optional<LidarScan> LoadLidar(size_t i) const override;
  std::optional<SE3> T_cam_lidar() const override { return T_cam_lidar_; }
  std::optional<cv::Mat> LoadGroundTruthDepth(size_t i) const override;
  std::optional<double> CameraHeight() const override { return kKittiCameraHeightM; }

 private:
  size_t CheckIndex(size_t i) const {
    if (i >= names_.size()) {
      throw std::out_of_range("frame " + std::to_string(i) + " of a sequence with " +
                              std::to_string(names_.size()) + " frames");
    }
    return i;
  }
  fs::path ImagePath(const fs::path& folder, size_t i) const {
    return folder / (names_[i] + ".png");
  }
  cv::Mat ReadDepth(size_t i) const;

  fs::path dir_;
  bool has_color_ = false;
  fs::path left_dir_;   // image_2 or image_0: defines the frames and Camera()
  fs::path right_dir_;  // image_3 or image_1; empty without a right camera
  bool right_color_ = false;
  fs::path depth_dir_;     // empty when absent
  fs::path velodyne_dir_;  // empty when absent
  std::vector<std::string> names_;
  std::vector<double> stamps_;
  double rate_hz_ = kDefaultRateHz;
  geometry::PinholeCamera camera_;
  double baseline_ = 0.0;
  std::optional<SE3> T_cam_lidar_;
  std::vector<SE3> gt_;  // T_world_cam of Camera(); empty without ground truth
};

KittiOdometrySequence::KittiOdometrySequence(const fs::path& dir) : dir_(dir) {
  const fs::path calib_file = dir_ / "calib.txt";
  const OdometryCalib calib = ReadOdometryCalib(calib_file);

  has_color_ = IsDir(dir_ / "image_2");
  left_dir_ = dir_ / (has_color_ ? "image_2" : "image_0");
  const size_t left_cam = has_color_ ? 2 : 0;
  if (!calib.P[left_cam]) {
    throw IoError(calib_file,
                  "no P" + std::to_string(left_cam) + " row for " + left_dir_.filename().string());
  }
  const RectifiedProjection left =
      DecomposeRectifiedProjection(*calib.P[left_cam], calib_file, calib.P_line[left_cam]);
  names_ = ListPngStems(left_dir_);
  const cv::Mat first = ReadImage(ImagePath(left_dir_, 0), has_color_);
  camera_ = geometry::PinholeCamera(first.cols, first.rows, left.K(0, 0), left.K(1, 1),
                                    left.K(0, 2), left.K(1, 2));
  if (const auto why = camera_.Validate()) {
    throw IoError(calib_file, calib.P_line[left_cam], "unusable camera: " + *why);
  }
  const SE3 T_cam_cam0 = left.T_cam_ref();

  const size_t right_cam = has_color_ ? 3 : 1;
  const fs::path right_dir = dir_ / ("image_" + std::to_string(right_cam));
  if (IsDir(right_dir)) {
    if (!calib.P[right_cam]) {
      throw IoError(calib_file, right_dir.filename().string() + " exists but there is no P" +
                                    std::to_string(right_cam) + " row");
    }
    const RectifiedProjection right =
        DecomposeRectifiedProjection(*calib.P[right_cam], calib_file, calib.P_line[right_cam]);
    right_dir_ = right_dir;
    right_color_ = has_color_;
    baseline_ = left.t.x() - right.t.x();
    if (!(baseline_ > 0)) {
      throw IoError(calib_file, "P" + std::to_string(right_cam) +
                                    " does not place the right camera right of the left one");
    }
  }

  if (IsDir(dir_ / "depth")) {
    if (has_color_) {
      depth_dir_ = dir_ / "depth";
    } else {
      notes_.push_back("depth/ ignored: it belongs to image_2, which is absent");
    }
  }
  if (IsDir(dir_ / "velodyne")) {
    if (calib.Tr) {
      const Mat34& Tr = *calib.Tr;
      if (!geometry::IsRotation(Tr.leftCols<3>(), 1e-2)) {
        throw IoError(calib_file, calib.Tr_line, "Tr rotation part is not a rotation matrix");
      }
      velodyne_dir_ = dir_ / "velodyne";
      T_cam_lidar_ = T_cam_cam0 * SE3::FromMatrix34(Tr);
    } else {
      notes_.push_back("velodyne/ ignored: calib.txt has no Tr row (velodyne to cam0)");
    }
  }

  // Every channel must cover every frame; finding a gap now beats failing mid-run.
  for (const fs::path& folder : {right_dir_, depth_dir_, velodyne_dir_}) {
    if (folder.empty()) continue;
    const std::string ext = folder == velodyne_dir_ ? ".bin" : ".png";
    for (const std::string& name : names_) {
      const fs::path f = folder / (name + ext);
      std::error_code ec;
      if (!fs::exists(f, ec)) {
        throw IoError(f, "missing (" + left_dir_.filename().string() + " has frame " + name + ")");
      }
    }
  }

  const fs::path times = dir_ / "times.txt";
  std::error_code ec;
  if (fs::exists(times, ec)) {
    stamps_ = ReadTimes(times);
    if (stamps_.size() != names_.size()) {
      throw IoError(times, "has " + std::to_string(stamps_.size()) + " timestamps but " +
                               left_dir_.filename().string() + " has " +
                               std::to_string(names_.size()) + " images");
    }
    rate_hz_ = MedianSpacingRate(stamps_);
  } else {
    rate_hz_ = kDefaultRateHz;
    for (size_t i = 0; i < names_.size(); ++i) {
      stamps_.push_back(static_cast<double>(i) / kDefaultRateHz);
    }
    notes_.push_back("no times.txt: 10 Hz assumed");
  }

  const fs::path poses =
      dir_.parent_path().parent_path() / "poses" / (dir_.filename().string() + ".txt");
  if (fs::exists(poses, ec)) {
    const Trajectory traj = ReadKittiTrajectory(poses, rate_hz_);
    if (traj.size() != names_.size()) {
      throw IoError(poses, "has " + std::to_string(traj.size()) + " poses but the sequence has " +
                               std::to_string(names_.size()) + " frames");
    }
    // The poses file describes cam0; move each pose to the camera of Camera().
    const SE3 T_cam0_cam = T_cam_cam0.Inverse();
    gt_.reserve(traj.size());
    for (const SE3& T_world_cam0 : traj.poses) gt_.push_back(T_world_cam0 * T_cam0_cam);
  } else {
    notes_.push_back("no ground truth (" + poses.string() + " not found)");
  }
}

std::vector<Channel> KittiOdometrySequence::Channels() const {
  std::vector<Channel> c;
  if (has_color_) c.push_back(Channel::kColor);
  if (!right_dir_.empty()) c.push_back(Channel::kRight);
  if (!depth_dir_.empty()) {
    c.push_back(Channel::kDepth);
    c.push_back(Channel::kGroundTruthDepth);
  }
  if (!velodyne_dir_.empty()) c.push_back(Channel::kLidar);
  if (!gt_.empty()) c.push_back(Channel::kGroundTruth);
  return c;
}

cv::Mat KittiOdometrySequence::ReadDepth(size_t i) const {
  const fs::path file = ImagePath(depth_dir_, i);
  cv::Mat depth = ReadDepthPng(file, kDepthPngScale);
  CheckSize(depth, camera_, file, "depth image");
  return depth;
}

Frame KittiOdometrySequence::LoadFrame(size_t i, const FrameRequest& request) const {
  CheckIndex(i);
  Frame f;
  f.index = i;
  f.timestamp = stamps_[i];
  f.name = names_[i];
  const fs::path left_file = ImagePath(left_dir_, i);
  cv::Mat left = ReadImage(left_file, has_color_);
  CheckSize(left, camera_, left_file, "image");
  if (has_color_) {
    // Grey from the colour image keeps gray, color, depth and Camera() pixel-aligned.
    cv::cvtColor(left, f.gray, cv::COLOR_BGR2GRAY);
    f.color = std::move(left);
  } else {
    f.gray = std::move(left);
  }
  if (request.right && !right_dir_.empty()) {
    const fs::path right_file = ImagePath(right_dir_, i);
    f.right = ReadImage(right_file, right_color_);
    CheckSize(f.right, camera_, right_file, "right image");
  }
  if (request.depth && !depth_dir_.empty()) f.depth = ReadDepth(i);
  if (!gt_.empty()) f.T_world_cam = gt_[i];
  return f;
}

std::optional<SE3> KittiOdometrySequence::GroundTruth(size_t i) const {
  CheckIndex(i);
  if (gt_.empty()) return std::nullopt;
  return gt_[i];
}

std::optional<LidarScan> KittiOdometrySequence::LoadLidar(size_t i) const {
  CheckIndex(i);
  if (velodyne_dir_.empty()) return std::nullopt;
  return ReadKittiVelodyneBin(velodyne_dir_ / (names_[i] + ".bin"));
}

std::optional<cv::Mat> KittiOdometrySequence::LoadGroundTruthDepth(size_t i) const {
  CheckIndex(i);
  if (depth_dir_.empty()) return std::nullopt;
  return ReadDepth(i);
}

}  // namespace

std::vector<double> ParseNumberList(const std::string& text, const fs::path& file, size_t line) {
  std::vector<double> values;
  std::istringstream ss(text);
  std::string token;
  while (ss >> token) {
    size_t used = 0;
    double v = 0.0;
    try {
      v = std::stod(token, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used == 0 || used != token.size()) {
      throw IoError(file, line, "not a number: '" + token + "'");
    }
    if (!std::isfinite(v)) throw IoError(file, line, "non-finite value '" + token + "'");
    values.push_back(v);
  }
  return values;
}

RectifiedProjection DecomposeRectifiedProjection(const Mat34& P, const fs::path& file,
                                                 size_t line) {
  RectifiedProjection out;
  out.K = P.leftCols<3>();
  const Eigen::Matrix3d& K = out.K;
  constexpr double kTol = 1e-9;
  const bool upper = std::abs(K(1, 0)) < kTol && std::abs(K(2, 0)) < kTol &&
                     std::abs(K(2, 1)) < kTol && std::abs(K(2, 2) - 1.0) < kTol;
  if (!upper) throw IoError(file, line, "projection is not of the form K [I | t]");
  if (!(K(0, 0) > 0) || !(K(1, 1) > 0)) {
    throw IoError(file, line, "projection has non-positive focal lengths");
  }
  out.t = K.inverse() * P.col(3);
  // Absurd but finite entries (fx = 1e-300) would otherwise turn into infinite offsets.
  if (!out.t.allFinite()) throw IoError(file, line, "projection gives a non-finite camera offset");
  return out;
}

std::vector<std::string> ListPngStems(const fs::path& dir) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) throw IoError(dir, "image folder does not exist");
  std::vector<std::string> stems;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->path().extension() == ".png" && it->is_regular_file(ec)) {
      stems.push_back(it->path().stem().string());
    }
  }
  if (ec) throw IoError(dir, "cannot list folder: " + ec.message());
  if (stems.empty()) throw IoError(dir, "no .png images in folder");
  // Shorter first, so that unpadded numeric names also sort by number.
  std::sort(stems.begin(), stems.end(), [](const std::string& a, const std::string& b) {
    return a.size() != b.size() ? a.size() < b.size() : a < b;
  });
  return stems;
}

bool LooksLikeKittiOdometrySequence(const fs::path& dir) {
  std::error_code ec;
  return (IsDir(dir / "image_0") || IsDir(dir / "image_2")) &&
         fs::is_regular_file(dir / "calib.txt", ec);
}

std::unique_ptr<Sequence> OpenKittiOdometry(const fs::path& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw IoError(path, "does not exist");
  if (!IsDir(path)) throw IoError(path, "is not a folder");
  const fs::path dir = Normalise(path);
  if (LooksLikeKittiOdometrySequence(dir)) return std::make_unique<KittiOdometrySequence>(dir);
  if (IsDir(dir / "image_0") || IsDir(dir / "image_2")) {
    throw IoError(dir / "calib.txt", "missing (needed by a KITTI odometry sequence)");
  }
  const fs::path seqs = dir / "sequences";
  if (!IsDir(seqs)) {
    throw IoError(dir,
                  "neither a KITTI odometry sequence (image_0/ or image_2/ and calib.txt) "
                  "nor a dataset root with sequences/");
  }
  std::vector<fs::path> found;
  for (fs::directory_iterator it(seqs, ec), end; !ec && it != end; it.increment(ec)) {
    if (LooksLikeKittiOdometrySequence(it->path())) found.push_back(it->path());
  }
  if (ec) throw IoError(seqs, "cannot list folder: " + ec.message());
  std::sort(found.begin(), found.end());
  if (found.empty()) throw IoError(seqs, "holds no KITTI odometry sequence");
  if (found.size() > 1) {
    std::string names;
    for (const fs::path& p : found) names += (names.empty() ? "" : ", ") + p.filename().string();
    throw IoError(seqs, "holds " + std::to_string(found.size()) + " sequences (" + names +
                            "): give one of them, e.g. " + found.front().string());
  }
  return std::make_unique<KittiOdometrySequence>(found.front());
}

}  // namespace hsdslam::io
