#include "viewer/viewer_export.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>
#include <stdexcept>

#include "eval/surface_metrics.h"
#include "eval/trajectory_metrics.h"
#include "io/error.h"
#include "io/sequence.h"
#include "viewer/viewer_assets.h"

namespace hsdslam::viewer {

namespace fs = std::filesystem;

void ViewerOptions::Check() const {
  if (max_points == 0) throw std::invalid_argument("ViewerOptions: max_points must be positive");
  if (thumbnail_width < 16 || thumbnail_width > 4096) {
    throw std::invalid_argument("ViewerOptions: thumbnail_width must be in [16, 4096]");
  }
  if (jpeg_quality < 1 || jpeg_quality > 100) {
    throw std::invalid_argument("ViewerOptions: jpeg_quality must be in [1, 100]");
  }
}

std::vector<size_t> DecimationIndices(size_t n, size_t max_points) {
  std::vector<size_t> indices;
  const size_t kept = std::min(n, max_points);
  indices.reserve(kept);
  // floor(i * n / kept): strictly increasing, first 0, last below n. long double holds the
  // product exactly for any point count a PLY file of this size can carry.
  for (size_t i = 0; i < kept; ++i) {
    indices.push_back(static_cast<size_t>(static_cast<long double>(i) * n / kept));
  }
  return indices;
}

io::PointCloud SelectPoints(const io::PointCloud& cloud, const std::vector<size_t>& indices) {
  io::PointCloud out;
  auto pick = [&indices](const auto& values, auto* kept) {
    if (values.empty()) return;
    kept->reserve(indices.size());
    for (size_t i : indices) kept->push_back(values.at(i));
  };
  pick(cloud.points, &out.points);
  pick(cloud.normals, &out.normals);
  pick(cloud.colors, &out.colors);
  for (const auto& [name, values] : cloud.extra) pick(values, &out.extra[name]);
  return out;
}

std::string Base64(std::string_view bytes) {
  static constexpr char kAlphabet[] =
      "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  out.reserve((bytes.size() + 2) / 3 * 4);
  for (size_t i = 0; i < bytes.size(); i += 3) {
    const size_t left = std::min<size_t>(3, bytes.size() - i);
    uint32_t v = 0;
    for (size_t k = 0; k < 3; ++k) {
      v = (v << 8) | (k < left ? static_cast<unsigned char>(bytes[i + k]) : 0u);
    }
    for (size_t k = 0; k < 4; ++k) {
      out.push_back(k <= left ? kAlphabet[(v >> (18 - 6 * k)) & 63] : '=');
    }
  }
  return out;
}

namespace {

template <typename T>
std::string Base64Of(const std::vector<T>& values) {
  return Base64(
      std::string_view(reinterpret_cast<const char*>(values.data()), values.size() * sizeof(T)));
}

// One CSV file as rows of fields, the header first; empty when the file is absent.
std::vector<std::vector<std::string>> ReadCsv(const fs::path& file) {
  std::vector<std::vector<std::string>> rows;
  std::ifstream in(file);
  if (!in) return rows;
  std::string line;
  while (std::getline(in, line)) {
    std::vector<std::string> fields;
    std::stringstream ss(line);
    std::string field;
    while (std::getline(ss, field, ',')) fields.push_back(field);
    if (!fields.empty()) rows.push_back(std::move(fields));
  }
  return rows;
}

// The column of `name` in a CSV header; throws when absent.
size_t Column(const std::vector<std::string>& header, const std::string& name,
              const fs::path& file) {
  const auto it = std::find(header.begin(), header.end(), name);
  if (it == header.end()) throw io::IoError(file, "no column '" + name + "'");
  return static_cast<size_t>(it - header.begin());
}

double ParseStamp(const std::string& s, const fs::path& file, size_t line) {
  try {
    size_t used = 0;
    const double v = std::stod(s, &used);
    if (used == s.size() && std::isfinite(v)) return v;
  } catch (const std::exception&) {
  }
  throw io::IoError(file, line, "expected a timestamp, got '" + s + "'");
}

size_t ParseIndex(const std::string& s, const fs::path& file, size_t line) {
  try {
    size_t used = 0;
    const unsigned long long v = std::stoull(s, &used);
    if (used == s.size()) return static_cast<size_t>(v);
  } catch (const std::exception&) {
  }
  throw io::IoError(file, line, "expected a frame index, got '" + s + "'");
}

// The run's per-frame table: frame index by timestamp, and the keyframe frames.
struct FrameTable {
  std::map<double, size_t> frame_at;
  std::vector<size_t> keyframes;
};

FrameTable ReadFrameTable(const fs::path& file) {
  FrameTable table;
  const auto rows = ReadCsv(file);
  if (rows.size() < 2) return table;
  const size_t c_frame = Column(rows[0], "frame", file);
  const size_t c_stamp = Column(rows[0], "timestamp", file);
  const auto kf = std::find(rows[0].begin(), rows[0].end(), "keyframe");
  for (size_t r = 1; r < rows.size(); ++r) {
    const auto& row = rows[r];
    if (row.size() < rows[0].size()) throw io::IoError(file, r + 1, "too few fields");
    const size_t frame = ParseIndex(row[c_frame], file, r + 1);
    table.frame_at[ParseStamp(row[c_stamp], file, r + 1)] = frame;
    if (kf != rows[0].end() && row[static_cast<size_t>(kf - rows[0].begin())] == "1") {
      table.keyframes.push_back(frame);
    }
  }
  return table;
}

// The frame of a timestamp: the table's nearest entry within a millisecond, else none.
std::optional<size_t> FrameAt(const FrameTable& table, double stamp) {
  auto it = table.frame_at.lower_bound(stamp - 1e-3);
  if (it == table.frame_at.end() || std::abs(it->first - stamp) > 1e-3) return std::nullopt;
  return it->second;
}

void ReadTrajectoryPart(const fs::path& out_dir, const FrameTable& table, ViewerData* data) {
  fs::path file = out_dir / "trajectory.tum";
  if (!fs::exists(file)) file = out_dir / "trajectory_online.tum";
  if (!fs::exists(file)) return;
  data->estimate = io::ReadTumTrajectory(file);
  std::map<size_t, size_t> pose_of_frame;
  for (size_t k = 0; k < data->estimate.size(); ++k) {
    const auto frame = FrameAt(table, data->estimate.stamps[k]);
    data->frame_of_pose.push_back(frame.value_or(k));
    pose_of_frame[data->frame_of_pose.back()] = k;
  }
  if (table.keyframes.empty()) return;
  data->keyframe.assign(data->estimate.size(), 0);
  for (size_t f : table.keyframes) {
    const auto it = pose_of_frame.find(f);
    if (it != pose_of_frame.end()) data->keyframe[it->second] = 1;
  }
}

// loops.csv of the sparse and hybrid systems: one row per loop, "frame" and "matched_frame".
void ReadLoops(const fs::path& file, ViewerData* data) {
  const auto rows = ReadCsv(file);
  if (rows.size() < 2) return;
  const size_t c_frame = Column(rows[0], "frame", file);
  const size_t c_match = Column(rows[0], "matched_frame", file);
  std::map<size_t, size_t> pose_of_frame;
  for (size_t k = 0; k < data->frame_of_pose.size(); ++k) pose_of_frame[data->frame_of_pose[k]] = k;
  for (size_t r = 1; r < rows.size(); ++r) {
    if (rows[r].size() <= std::max(c_frame, c_match)) continue;
    const auto a = pose_of_frame.find(ParseIndex(rows[r][c_frame], file, r + 1));
    const auto b = pose_of_frame.find(ParseIndex(rows[r][c_match], file, r + 1));
    if (a != pose_of_frame.end() && b != pose_of_frame.end()) {
      data->loops.emplace_back(a->second, b->second);
    }
  }
}

// Ground-truth positions moved into the estimate's frame by the SE(3) alignment of the ATE.
std::vector<geometry::Vec3> AlignedGroundTruth(const io::Trajectory& gt,
                                               const io::Trajectory& est) {
  if (gt.size() < 3 || est.size() < 3) return {};
  const eval::AssociatedPoses pairs = eval::AssociateByTimestamp(gt, est, 0.02);
  if (pairs.size() < 3) return {};
  const geometry::Sim3 T_est_gt = eval::ComputeAte(pairs, eval::Alignment::kSE3).T_gt_est.Inverse();
  std::vector<geometry::Vec3> positions;
  positions.reserve(gt.size());
  for (const geometry::SE3& T : gt.poses) positions.push_back(T_est_gt * T.Translation());
  return positions;
}

// The sequence's own ground truth for the frames of the estimate.
io::Trajectory SequenceGroundTruth(const io::Sequence& seq, const ViewerData& data) {
  io::Trajectory gt;
  for (size_t k = 0; k < data.estimate.size(); ++k) {
    const size_t f = data.frame_of_pose[k];
    if (f >= seq.NumFrames()) continue;
    if (const auto T = seq.GroundTruth(f)) {
      gt.stamps.push_back(data.estimate.stamps[k]);
      gt.poses.push_back(*T);
    }
  }
  return gt;
}

std::string EncodeThumbnail(const io::Frame& frame, const ViewerOptions& options) {
  const cv::Mat& image = frame.color.empty() ? frame.gray : frame.color;
  const double s = static_cast<double>(options.thumbnail_width) / image.cols;
  cv::Mat small;
  cv::resize(image, small, cv::Size(), std::min(1.0, s), std::min(1.0, s), cv::INTER_AREA);
  std::vector<uchar> jpeg;
  cv::imencode(".jpg", small, jpeg, {cv::IMWRITE_JPEG_QUALITY, options.jpeg_quality});
  return std::string(jpeg.begin(), jpeg.end());
}

// Thumbnails of poses spread evenly over the estimate, within the byte budget.
void ReadThumbnails(const io::Sequence& seq, const ViewerOptions& options, ViewerData* data) {
  const std::vector<size_t> poses = DecimationIndices(data->estimate.size(), options.max_images);
  size_t bytes = 0;
  for (size_t k : poses) {
    const size_t f = data->frame_of_pose[k];
    if (f >= seq.NumFrames()) continue;
    std::string jpeg = EncodeThumbnail(seq.LoadFrame(f, {false, false}), options);
    bytes += jpeg.size();
    if (bytes > options.max_image_bytes) break;
    data->images.push_back({k, std::move(jpeg)});
  }
}

// Camera, ground truth and images from the sequence summary.json names, when it can be opened.
void ReadSequencePart(const fs::path& root, const ViewerSources& sources,
                      const ViewerOptions& options, ViewerData* data) {
  std::unique_ptr<io::Sequence> seq;
  try {
    seq = io::OpenSequence(root);
  } catch (const std::exception& e) {
    spdlog::warn("viewer: no camera images or ground truth: {}", e.what());
    return;
  }
  data->camera = seq->Camera();
  if (sources.gt.empty())
    data->gt = AlignedGroundTruth(SequenceGroundTruth(*seq, *data), data->estimate);
  if (sources.images) ReadThumbnails(*seq, options, data);
}

void ReadMapPart(const fs::path& out_dir, const fs::path& reference, const ViewerOptions& options,
                 ViewerData* data) {
  const fs::path file = out_dir / "map.ply";
  if (!fs::exists(file)) return;
  const io::PointCloud full = io::ReadPly(file);
  data->map_points_total = full.size();
  data->map = SelectPoints(full, DecimationIndices(full.size(), options.max_points));
  if (reference.empty() || data->map.size() == 0) return;
  const io::PointCloud ref = io::ReadPly(reference);
  if (ref.size() == 0) throw io::IoError(reference, "the reference has no points");
  std::vector<geometry::Vec3> queries, targets;
  for (const auto& p : data->map.points) queries.push_back(p.cast<double>());
  for (const auto& p : ref.points) targets.push_back(p.cast<double>());
  for (double d : eval::NearestNeighborDistances(queries, targets)) {
    data->error.push_back(static_cast<float>(d));
  }
}

// The run's input: the given one, else the one summary.json names (empty: none).
fs::path SequenceOf(const ViewerSources& sources, const nlohmann::json& info) {
  if (!sources.sequence.empty()) return sources.sequence;
  if (info.is_object() && info.contains("sequence") && info["sequence"].is_string()) {
    return info["sequence"].get<std::string>();
  }
  return {};
}

// The reference surface: the given one, else the sequence's surface.ply when asked for and there.
fs::path ReferenceOf(const ViewerSources& sources, const fs::path& sequence) {
  if (!sources.reference.empty() || !sources.sequence_reference || sequence.empty()) {
    return sources.reference;
  }
  return fs::exists(sequence / "surface.ply") ? sequence / "surface.ply" : fs::path();
}

}  // namespace

ViewerData LoadRunOutputs(const fs::path& out_dir, const ViewerSources& sources,
                          const ViewerOptions& options) {
  options.Check();
  if (!fs::is_directory(out_dir)) throw io::IoError(out_dir, "not a folder");
  ViewerData data;
  data.title = fs::absolute(out_dir).lexically_normal().string();
  std::ifstream summary_file(out_dir / "summary.json");
  if (summary_file) data.info = nlohmann::json::parse(summary_file, nullptr, false);
  if (data.info.is_discarded()) throw io::IoError(out_dir / "summary.json", "not valid JSON");
  const fs::path sequence = SequenceOf(sources, data.info);
  ReadMapPart(out_dir, ReferenceOf(sources, sequence), options, &data);
  ReadTrajectoryPart(out_dir, ReadFrameTable(out_dir / "frames.csv"), &data);
  ReadLoops(out_dir / "loops.csv", &data);
  if (!sources.gt.empty()) {
    data.gt = AlignedGroundTruth(io::ReadTrajectory(sources.gt), data.estimate);
  }
  if (!sequence.empty()) ReadSequencePart(sequence, sources, options, &data);
  return data;
}

namespace {

nlohmann::json MapJson(const ViewerData& data) {
  const io::PointCloud& map = data.map;
  std::vector<float> xyz;
  xyz.reserve(3 * map.size());
  for (const auto& p : map.points) xyz.insert(xyz.end(), {p.x(), p.y(), p.z()});
  nlohmann::json j = {
      {"count", map.size()}, {"total", data.map_points_total}, {"position", Base64Of(xyz)}};
  if (!map.colors.empty()) {
    std::vector<uint8_t> rgb;
    rgb.reserve(3 * map.size());
    for (const auto& c : map.colors) rgb.insert(rgb.end(), c.begin(), c.end());
    j["color"] = Base64Of(rgb);
  }
  const auto conf = map.extra.find("confidence");
  if (conf != map.extra.end()) j["confidence"] = Base64Of(conf->second);
  if (!data.error.empty()) j["error"] = Base64Of(data.error);
  return j;
}

// Each pose as its row-major 3x4 [R|t] (T_world_cam).
nlohmann::json TrajectoryJson(const ViewerData& data) {
  std::vector<float> poses;
  poses.reserve(12 * data.estimate.size());
  for (const geometry::SE3& T : data.estimate.poses) {
    const geometry::Mat34 M = T.Matrix34();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 4; ++c) poses.push_back(static_cast<float>(M(r, c)));
    }
  }
  std::vector<uint32_t> frames(data.frame_of_pose.begin(), data.frame_of_pose.end());
  std::vector<float> gt;
  for (const auto& p : data.gt) gt.insert(gt.end(), {float(p.x()), float(p.y()), float(p.z())});
  std::vector<uint32_t> loops;
  for (const auto& [a, b] : data.loops) loops.insert(loops.end(), {uint32_t(a), uint32_t(b)});
  return {{"count", data.estimate.size()}, {"pose", Base64Of(poses)},
          {"frame", Base64Of(frames)},     {"keyframe", Base64Of(data.keyframe)},
          {"gtCount", data.gt.size()},     {"gt", Base64Of(gt)},
          {"loops", Base64Of(loops)}};
}

nlohmann::json PageJson(const ViewerData& data) {
  nlohmann::json j = {{"title", data.title},
                      {"map", MapJson(data)},
                      {"trajectory", TrajectoryJson(data)},
                      {"images", nlohmann::json::array()}};
  if (data.camera) {
    const geometry::PinholeCamera& c = *data.camera;
    j["camera"] = {{"width", c.width()}, {"height", c.height()}, {"fx", c.fx()},
                   {"fy", c.fy()},       {"cx", c.cx()},         {"cy", c.cy()}};
  }
  for (const Thumbnail& t : data.images) {
    j["images"].push_back({{"pose", t.pose}, {"jpeg", Base64(t.jpeg)}});
  }
  j["info"] = nlohmann::json::object();
  for (const char* key : {"system", "mode", "depth_source", "frames", "frames_with_pose",
                          "keyframes", "ate_se3_rmse_m", "stable_surfels", "wall_s"}) {
    if (data.info.is_object() && data.info.contains(key)) j["info"][key] = data.info[key];
  }
  return j;
}

// `text` with the one occurrence of `marker` replaced; throws when the template lacks it.
void ReplaceMarker(std::string* text, std::string_view marker, std::string_view value) {
  const size_t at = text->find(marker);
  if (at == std::string::npos) {
    throw std::logic_error("viewer template: no marker " + std::string(marker));
  }
  text->replace(at, marker.size(), value);
}

}  // namespace

std::string RenderViewerHtml(const ViewerData& data) {
  // "</" inside the JSON would end its <script> element early.
  std::string json = PageJson(data).dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  for (size_t at = json.find("</"); at != std::string::npos; at = json.find("</", at + 2)) {
    json.replace(at, 2, "<\\/");
  }
  std::string page(assets::ViewerTemplateHtml());
  ReplaceMarker(&page, "@THREE_BASE64@", Base64(assets::ThreeModuleJs()));
  ReplaceMarker(&page, "@ORBIT_CONTROLS_BASE64@", Base64(assets::OrbitControlsJs()));
  ReplaceMarker(&page, "@DATA_JSON@", json);
  return page;
}

size_t WriteViewer(const fs::path& out_dir, const fs::path& file, const ViewerSources& sources,
                   const ViewerOptions& options) {
  const std::string page = RenderViewerHtml(LoadRunOutputs(out_dir, sources, options));
  const fs::path tmp = file.string() + ".tmp";
  {
    std::ofstream out(tmp, std::ios::binary);
    if (!out) throw io::IoError(tmp, "cannot write");
    out.write(page.data(), static_cast<std::streamsize>(page.size()));
    if (!out) throw io::IoError(tmp, "write failed");
  }
  fs::rename(tmp, file);
  return page.size();
}

}  // namespace hsdslam::viewer
