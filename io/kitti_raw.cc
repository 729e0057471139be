#include "io/kitti_raw.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <map>
#include <numbers>
#include <opencv2/imgproc.hpp>
#include <stdexcept>

#include "io/depth_image.h"
#include "io/error.h"
#include "io/kitti_odometry.h"
#include "io/lidar.h"

namespace hsdslam::io {

namespace fs = std::filesystem;
using geometry::Mat3;
using geometry::SE3;
using geometry::SO3;
using geometry::Vec3;

namespace {

constexpr double kKittiCameraHeightM = 1.65;
constexpr double kDefaultRateHz = 10.0;
constexpr double kDepthPngScale = 256.0;
constexpr double kRotationTolerance = 1e-2;

bool IsDir(const fs::path& p) {
  std::error_code ec;
  return fs::is_directory(p, ec);
}

bool IsFile(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p, ec);
}

std::ifstream OpenText(const fs::path& file) {
  if (!IsFile(file)) throw IoError(file, "file does not exist");
  std::ifstream in(file);
  if (!in) throw IoError(file, "cannot open for reading");
  return in;
}

// "KEY: values" calibration files; values are parsed only when asked for, because some keys
// (calib_time) are not numbers.
class KeyValueFile {
 public:
  explicit KeyValueFile(fs::path file) : file_(std::move(file)) {
    std::ifstream in = OpenText(file_);
    std::string line;
    size_t line_no = 0;
    while (std::getline(in, line)) {
      ++line_no;
      if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
      const auto colon = line.find(':');
      if (colon == std::string::npos) throw IoError(file_, line_no, "expected 'KEY: values'");
      std::string key = line.substr(0, colon);
      key.erase(0, key.find_first_not_of(" \t"));
      key.erase(key.find_last_not_of(" \t") + 1);
      entries_[key] = {line.substr(colon + 1), line_no};
    }
  }

  const fs::path& file() const { return file_; }
  bool Has(const std::string& key) const { return entries_.count(key) > 0; }
  size_t Line(const std::string& key) const { return Find(key).line; }

  std::vector<double> Numbers(const std::string& key, size_t count) const {
    const Entry& e = Find(key);
    std::vector<double> v = ParseNumberList(e.text, file_, e.line);
    if (v.size() != count) {
      throw IoError(file_, e.line,
                    "expected " + std::to_string(count) + " numbers for " + key + ", found " +
                        std::to_string(v.size()));
    }
    return v;
  }

  Mat3 Rotation(const std::string& key) const {
    const std::vector<double> v = Numbers(key, 9);
    Mat3 R;
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 3; ++c) R(r, c) = v[static_cast<size_t>(3 * r + c)];
    }
    if (!geometry::IsRotation(R, kRotationTolerance)) {
      throw IoError(file_, Line(key), key + " is not a rotation matrix");
    }
    return R;
  }

  Eigen::Matrix<double, 3, 4> Projection(const std::string& key) const {
    const std::vector<double> v = Numbers(key, 12);
    Eigen::Matrix<double, 3, 4> P;
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 4; ++c) P(r, c) = v[static_cast<size_t>(4 * r + c)];
    }
    return P;
  }

  // [R|T] rigid transform stored as two entries (calib_velo_to_cam.txt, calib_imu_to_velo.txt).
  SE3 RigidTransform() const {
    const std::vector<double> t = Numbers("T", 3);
    return SE3(SO3(Rotation("R")), Vec3(t[0], t[1], t[2]));
  }

 private:
  struct Entry {
    std::string text;
    size_t line = 0;
  };
  const Entry& Find(const std::string& key) const {
    const auto it = entries_.find(key);
    if (it == entries_.end()) throw IoError(file_, "no " + key + " entry");
    return it->second;
  }

  fs::path file_;
  std::map<std::string, Entry> entries_;
};

std::vector<int64_t> ReadTimestampsNs(const fs::path& file) {
  std::ifstream in = OpenText(file);
  std::vector<int64_t> ns;
  std::string line;
  size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.find_first_not_of(" \t\r") == std::string::npos) continue;
    const auto t = ParseKittiTimestampNs(line);
    if (!t) {
      throw IoError(file, line_no, "expected a timestamp like '2011-09-26 13:02:25.964389445'");
    }
    ns.push_back(*t);
  }
  if (ns.empty()) throw IoError(file, "no timestamps in file");
  return ns;
}

// KITTI raw frame names are the frame numbers (0000000025 -> 25).
std::optional<size_t> FrameNumber(const std::string& stem) {
  if (stem.empty() || stem.size() > 12) return std::nullopt;
  size_t n = 0;
  for (char c : stem) {
    if (c < '0' || c > '9') return std::nullopt;
    n = n * 10 + static_cast<size_t>(c - '0');
  }
  return n;
}

void CheckSize(const cv::Mat& img, const geometry::PinholeCamera& cam, const fs::path& file,
               const std::string& what) {
  CheckImageSize(img, cam.width(), cam.height(), file, what);
}

class KittiRawSequence final : public Sequence {
 public:
  explicit KittiRawSequence(const fs::path& drive_dir);

  std::string Format() const override { return "kitti-raw"; }
  fs::path Root() const override { return drive_dir_; }
  size_t NumFrames() const override { return names_.size(); }
  Frame LoadFrame(size_t i) const override { return LoadFrame(i, FrameRequest{}); }
  Frame LoadFrame(size_t i, const FrameRequest& request) const override;
  double Timestamp(size_t i) const override { return stamps_.at(CheckIndex(i)); }
  std::string FrameName(size_t i) const override { return names_.at(CheckIndex(i)); }
  geometry::PinholeCamera Camera() const override { return camera_; }
  double Baseline() const override { return baseline_; }
  double RateHz() const override { return rate_hz_; }
  std::vector<Channel> Channels() const override;
  std::optional<SE3> GroundTruth(size_t i) const override { return gt_.at(CheckIndex(i)); }
  std::optional<LidarScan> LoadLidar(size_t i) const override;
  std::optional<SE3> T_cam_lidar() const override { return T_cam_velo_; }
  std::optional<cv::Mat> LoadGroundTruthDepth(size_t i) const override;
  std::optional<double> CameraHeight() const override { return kKittiCameraHeightM; }

 private:
  size_t CheckIndex(size_t i) const {
    if (i >= names_.size()) {
      throw std::out_of_range("frame " + std::to_string(i) + " of a drive with " +
                              std::to_string(names_.size()) + " frames");
    }
    return i;
  }
  void ReadTimestamps();
  void ReadGroundTruth(const SE3& T_cam_velo, const fs::path& date_dir);

  fs::path drive_dir_;
  bool has_color_ = false;
  fs::path left_dir_;
  fs::path right_dir_;
  fs::path velodyne_dir_;
  fs::path gt_depth_dir_;
  std::vector<std::string> names_;
  std::vector<double> stamps_;
  double rate_hz_ = kDefaultRateHz;
  geometry::PinholeCamera camera_;
  double baseline_ = 0.0;
  std::optional<SE3> T_cam_velo_;
  std::vector<std::optional<SE3>> gt_;
  bool any_gt_ = false;
};

KittiRawSequence::KittiRawSequence(const fs::path& drive_dir) : drive_dir_(drive_dir) {
  const fs::path date_dir = drive_dir_.parent_path();
  const KeyValueFile cam_calib(date_dir / "calib_cam_to_cam.txt");

  has_color_ = IsDir(drive_dir_ / "image_02" / "data");
  const std::string left_id = has_color_ ? "02" : "00";
  const std::string right_id = has_color_ ? "03" : "01";
  left_dir_ = drive_dir_ / ("image_" + left_id) / "data";
  names_ = ListPngStems(left_dir_);

  const RectifiedProjection left =
      DecomposeRectifiedProjection(cam_calib.Projection("P_rect_" + left_id), cam_calib.file(),
                                   cam_calib.Line("P_rect_" + left_id));
  const fs::path first_file = left_dir_ / (names_.front() + ".png");
  const cv::Mat first = ReadImage(first_file, has_color_);
  camera_ = geometry::PinholeCamera(first.cols, first.rows, left.K(0, 0), left.K(1, 1),
                                    left.K(0, 2), left.K(1, 2));
  if (const auto why = camera_.Validate()) {
    throw IoError(cam_calib.file(), cam_calib.Line("P_rect_" + left_id),
                  "unusable camera: " + *why);
  }
  if (cam_calib.Has("S_rect_" + left_id)) {
    const std::vector<double> s = cam_calib.Numbers("S_rect_" + left_id, 2);
    if (std::lround(s[0]) != first.cols || std::lround(s[1]) != first.rows) {
      throw IoError(first_file, "image is " + std::to_string(first.cols) + "x" +
                                    std::to_string(first.rows) + " but S_rect_" + left_id + " in " +
                                    cam_calib.file().string() + " says " +
                                    std::to_string(std::lround(s[0])) + "x" +
                                    std::to_string(std::lround(s[1])));
    }
  }

  const fs::path right_dir = drive_dir_ / ("image_" + right_id) / "data";
  if (IsDir(right_dir)) {
    const RectifiedProjection right =
        DecomposeRectifiedProjection(cam_calib.Projection("P_rect_" + right_id), cam_calib.file(),
                                     cam_calib.Line("P_rect_" + right_id));
    baseline_ = left.t.x() - right.t.x();
    if (!(baseline_ > 0)) {
      throw IoError(cam_calib.file(), cam_calib.Line("P_rect_" + right_id),
                    "P_rect_" + right_id + " does not place the right camera right of the left");
    }
    right_dir_ = right_dir;
    for (const std::string& name : names_) {
      const fs::path f = right_dir_ / (name + ".png");
      if (!IsFile(f)) throw IoError(f, "missing (the left camera has frame " + name + ")");
    }
  }

  ReadTimestamps();

  // The rectified left camera from velodyne: rectify cam0's frame, then shift by P_rect's offset.
  const fs::path velo_calib_file = date_dir / "calib_velo_to_cam.txt";
  std::optional<SE3> T_cam_velo;
  if (IsFile(velo_calib_file)) {
    const KeyValueFile velo_calib(velo_calib_file);
    const SE3 T_rect0_cam0(SO3(cam_calib.Rotation("R_rect_00")), Vec3::Zero());
    T_cam_velo = left.T_cam_ref() * T_rect0_cam0 * velo_calib.RigidTransform();
  }
  if (IsDir(drive_dir_ / "velodyne_points" / "data")) {
    if (T_cam_velo) {
      velodyne_dir_ = drive_dir_ / "velodyne_points" / "data";
      T_cam_velo_ = T_cam_velo;
    } else {
      notes_.push_back("velodyne_points ignored: " + velo_calib_file.string() + " not found");
    }
  }

  gt_.assign(names_.size(), std::nullopt);
  if (IsDir(drive_dir_ / "oxts" / "data")) {
    if (T_cam_velo) {
      ReadGroundTruth(*T_cam_velo, date_dir);
    } else {
      notes_.push_back("oxts ignored: " + velo_calib_file.string() + " not found");
    }
  } else {
    notes_.push_back("no oxts/data: no ground truth");
  }

  // KITTI depth benchmark layout beside the date folder (train/ or val/), or inside the drive.
  const std::string drive = drive_dir_.filename().string();
  for (const fs::path& candidate :
       {date_dir.parent_path() / "train" / drive / "proj_depth" / "groundtruth" / "image_02",
        date_dir.parent_path() / "val" / drive / "proj_depth" / "groundtruth" / "image_02",
        drive_dir_ / "proj_depth" / "groundtruth" / "image_02"}) {
    if (IsDir(candidate)) {
      if (has_color_) {
        gt_depth_dir_ = candidate;
      } else {
        notes_.push_back("depth ground truth ignored: it belongs to image_02, which is absent");
      }
      break;
    }
  }
}

void KittiRawSequence::ReadTimestamps() {
  const fs::path file = left_dir_.parent_path() / "timestamps.txt";
  std::vector<size_t> numbers;
  for (const std::string& name : names_) {
    const auto n = FrameNumber(name);
    if (!n) {
      throw IoError(left_dir_ / (name + ".png"),
                    "frame name is not a frame number, so it has no timestamp");
    }
    numbers.push_back(*n);
  }
  if (!IsFile(file)) {
    for (size_t n : numbers) stamps_.push_back(static_cast<double>(n) / kDefaultRateHz);
    notes_.push_back("no " + file.string() + ": 10 Hz assumed");
    return;
  }
  const std::vector<int64_t> ns = ReadTimestampsNs(file);
  for (size_t k = 0; k < numbers.size(); ++k) {
    if (numbers[k] >= ns.size()) {
      throw IoError(file, "has " + std::to_string(ns.size()) + " lines, but frame " + names_[k] +
                              " needs line " + std::to_string(numbers[k] + 1));
    }
    stamps_.push_back(static_cast<double>(ns[numbers[k]] - ns[numbers.front()]) * 1e-9);
  }
  for (size_t k = 1; k < stamps_.size(); ++k) {
    if (!(stamps_[k] > stamps_[k - 1])) {
      throw IoError(file, numbers[k] + 1, "timestamps must increase with the frame number");
    }
  }
  // The rate of the whole recording, not only of the frames kept, which may skip some.
  std::vector<int64_t> dt;
  for (size_t k = 1; k < ns.size(); ++k) dt.push_back(ns[k] - ns[k - 1]);
  if (dt.empty()) {
    notes_.push_back(file.string() + " has one line: 10 Hz assumed");
    return;
  }
  std::nth_element(dt.begin(), dt.begin() + static_cast<std::ptrdiff_t>(dt.size() / 2), dt.end());
  const int64_t median = dt[dt.size() / 2];
  if (median <= 0) throw IoError(file, "timestamps do not increase");
  rate_hz_ = 1e9 / static_cast<double>(median);
}

void KittiRawSequence::ReadGroundTruth(const SE3& T_cam_velo, const fs::path& date_dir) {
  const fs::path imu_calib_file = date_dir / "calib_imu_to_velo.txt";
  if (!IsFile(imu_calib_file)) {
    notes_.push_back("oxts ignored: " + imu_calib_file.string() + " not found");
    return;
  }
  const SE3 T_velo_imu = KeyValueFile(imu_calib_file).RigidTransform();
  const SE3 T_cam_imu = T_cam_velo * T_velo_imu;

  const fs::path oxts_dir = drive_dir_ / "oxts" / "data";
  std::vector<std::pair<size_t, fs::path>> files;  // frame number, file
  std::error_code ec;
  for (fs::directory_iterator it(oxts_dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->path().extension() != ".txt") continue;
    if (const auto n = FrameNumber(it->path().stem().string())) files.emplace_back(*n, it->path());
  }
  if (ec) throw IoError(oxts_dir, "cannot list folder: " + ec.message());
  if (files.empty()) {
    notes_.push_back("oxts/data holds no packets: no ground truth");
    return;
  }
  std::sort(files.begin(), files.end());
  std::vector<OxtsPacket> packets;
  for (const auto& [n, file] : files) packets.push_back(ReadOxtsPacket(file));
  const std::vector<SE3> T_imu0_imu = OxtsToPoses(packets);

  // World = the left camera at the first OXTS packet, as in the KITTI odometry poses.
  std::map<size_t, SE3> by_number;
  const SE3 T_imu_cam = T_cam_imu.Inverse();
  for (size_t k = 0; k < files.size(); ++k) {
    const SE3 T_world_cam = T_cam_imu * T_imu0_imu[k] * T_imu_cam;
    if (!T_world_cam.Translation().allFinite()) {
      throw IoError(files[k].second, "position out of range (latitude too close to a pole?)");
    }
    by_number[files[k].first] = T_world_cam;
  }
  size_t with_gt = 0;
  for (size_t i = 0; i < names_.size(); ++i) {
    const auto it = by_number.find(*FrameNumber(names_[i]));
    if (it != by_number.end()) {
      gt_[i] = it->second;
      ++with_gt;
    }
  }
  any_gt_ = with_gt > 0;
  if (with_gt < names_.size()) {
    notes_.push_back("ground truth (oxts) for " + std::to_string(with_gt) + " of " +
                     std::to_string(names_.size()) + " frames");
  }
}

std::vector<Channel> KittiRawSequence::Channels() const {
  std::vector<Channel> c;
  if (has_color_) c.push_back(Channel::kColor);
  if (!right_dir_.empty()) c.push_back(Channel::kRight);
  if (!velodyne_dir_.empty()) c.push_back(Channel::kLidar);
  if (any_gt_) c.push_back(Channel::kGroundTruth);
  if (!gt_depth_dir_.empty()) c.push_back(Channel::kGroundTruthDepth);
  return c;
}

Frame KittiRawSequence::LoadFrame(size_t i, const FrameRequest& request) const {
  CheckIndex(i);
  Frame f;
  f.index = i;
  f.timestamp = stamps_[i];
  f.name = names_[i];
  const fs::path left_file = left_dir_ / (names_[i] + ".png");
  cv::Mat left = ReadImage(left_file, has_color_);
  CheckSize(left, camera_, left_file, "image");
  if (has_color_) {
    // Grey from the colour image keeps gray, color and Camera() pixel-aligned.
    cv::cvtColor(left, f.gray, cv::COLOR_BGR2GRAY);
    f.color = std::move(left);
  } else {
    f.gray = std::move(left);
  }
  if (request.right && !right_dir_.empty()) {
    const fs::path right_file = right_dir_ / (names_[i] + ".png");
    f.right = ReadImage(right_file, has_color_);
    CheckSize(f.right, camera_, right_file, "right image");
  }
  f.T_world_cam = gt_[i];
  return f;
}

std::optional<LidarScan> KittiRawSequence::LoadLidar(size_t i) const {
  CheckIndex(i);
  if (velodyne_dir_.empty()) return std::nullopt;
  const fs::path file = velodyne_dir_ / (names_[i] + ".bin");
  if (!IsFile(file)) return std::nullopt;  // drives may lack a scan for some frames
  return ReadKittiVelodyneBin(file);
}

std::optional<cv::Mat> KittiRawSequence::LoadGroundTruthDepth(size_t i) const {
  CheckIndex(i);
  if (gt_depth_dir_.empty()) return std::nullopt;
  const fs::path file = gt_depth_dir_ / (names_[i] + ".png");
  // The benchmark leaves out the first and last frames of each drive.
  if (!IsFile(file)) return std::nullopt;
  cv::Mat depth = ReadDepthPng(file, kDepthPngScale);
  CheckSize(depth, camera_, file, "depth image");
  return depth;
}

}  // namespace

std::optional<int64_t> ParseKittiTimestampNs(const std::string& text) {
  int year = 0, month = 0, day = 0, hour = 0, minute = 0, second = 0;
  int used = 0;
  if (std::sscanf(text.c_str(), "%4d-%2d-%2d %2d:%2d:%2d%n", &year, &month, &day, &hour, &minute,
                  &second, &used) != 6) {
    return std::nullopt;
  }
  // The range keeps nanoseconds since 1970 inside int64.
  if (year < 1900 || year > 2200) return std::nullopt;
  if (hour < 0 || hour > 23 || minute < 0 || minute > 59 || second < 0 || second > 60) {
    return std::nullopt;
  }
  const std::chrono::year_month_day ymd{std::chrono::year(year),
                                        std::chrono::month(static_cast<unsigned>(month)),
                                        std::chrono::day(static_cast<unsigned>(day))};
  if (!ymd.ok()) return std::nullopt;
  int64_t frac_ns = 0;
  size_t pos = static_cast<size_t>(used);
  if (pos < text.size() && text[pos] == '.') {
    ++pos;
    int digits = 0;
    while (pos < text.size() && text[pos] >= '0' && text[pos] <= '9') {
      if (digits < 9) {
        frac_ns = frac_ns * 10 + (text[pos] - '0');
        ++digits;
      }
      ++pos;
    }
    if (digits == 0) return std::nullopt;
    for (; digits < 9; ++digits) frac_ns *= 10;
  }
  if (text.find_first_not_of(" \t\r\n", pos) != std::string::npos) return std::nullopt;
  const int64_t days = std::chrono::sys_days(ymd).time_since_epoch().count();
  const int64_t sec = days * 86400 + hour * 3600 + minute * 60 + second;
  return sec * 1000000000LL + frac_ns;
}

OxtsPacket ReadOxtsPacket(const fs::path& file) {
  std::ifstream in = OpenText(file);
  std::string line;
  size_t line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.find_first_not_of(" \t\r") != std::string::npos) break;
  }
  const std::vector<double> v = ParseNumberList(line, file, line_no);
  if (v.size() < 6) {
    throw IoError(file, line_no == 0 ? 1 : line_no,
                  "expected at least 6 numbers (lat lon alt roll pitch yaw), found " +
                      std::to_string(v.size()));
  }
  OxtsPacket p{v[0], v[1], v[2], v[3], v[4], v[5]};
  if (std::abs(p.lat_deg) >= 90.0 || std::abs(p.lon_deg) > 360.0) {
    throw IoError(file, line_no, "latitude or longitude out of range");
  }
  return p;
}

std::vector<SE3> OxtsToPoses(const std::vector<OxtsPacket>& packets) {
  std::vector<SE3> poses;
  if (packets.empty()) return poses;
  constexpr double kEarthRadiusM = 6378137.0;
  constexpr double kPi = std::numbers::pi;
  const double scale = std::cos(packets.front().lat_deg * kPi / 180.0);
  std::optional<SE3> T_imu0_world;
  for (const OxtsPacket& p : packets) {
    const Vec3 t(scale * p.lon_deg * kPi * kEarthRadiusM / 180.0,
                 scale * kEarthRadiusM * std::log(std::tan((90.0 + p.lat_deg) * kPi / 360.0)),
                 p.alt_m);
    const Eigen::Matrix3d R =
        (Eigen::AngleAxisd(p.yaw, Vec3::UnitZ()) * Eigen::AngleAxisd(p.pitch, Vec3::UnitY()) *
         Eigen::AngleAxisd(p.roll, Vec3::UnitX()))
            .toRotationMatrix();
    const SE3 T_world_imu(SO3(R), t);
    if (!T_imu0_world) T_imu0_world = T_world_imu.Inverse();
    poses.push_back(*T_imu0_world * T_world_imu);
  }
  return poses;
}

bool LooksLikeKittiRawDrive(const fs::path& dir) {
  return IsDir(dir / "image_02" / "data") || IsDir(dir / "image_00" / "data");
}

std::unique_ptr<Sequence> OpenKittiRaw(const fs::path& drive_dir) {
  std::error_code ec;
  if (!fs::exists(drive_dir, ec)) throw IoError(drive_dir, "does not exist");
  if (!IsDir(drive_dir)) throw IoError(drive_dir, "is not a folder");
  fs::path dir = fs::absolute(drive_dir).lexically_normal();
  if (dir.filename().empty() && dir.has_parent_path()) dir = dir.parent_path();
  if (!LooksLikeKittiRawDrive(dir)) {
    throw IoError(dir, "not a KITTI raw drive (no image_02/data or image_00/data)");
  }
  return std::make_unique<KittiRawSequence>(dir);
}

}  // namespace hsdslam::io
