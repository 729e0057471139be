// A run's outputs as one self-contained HTML page (three.js inlined, data as base64 typed
// arrays): the surfel map, the estimated and ground-truth trajectories, keyframes, loop edges and
// the camera with its image at a chosen frame. The page opens from file:// with no network.
#pragma once

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "geometry/pinhole_camera.h"
#include "geometry/se3.h"
#include "io/ply.h"
#include "io/trajectory.h"

namespace hsdslam::viewer {

struct ViewerOptions {
  // Maps larger than this are decimated by a deterministic stride, so that a laptop browser still
  // draws them smoothly (about 16 bytes of page per point).
  size_t max_points = 1'000'000;
  size_t max_images = 150;             // camera thumbnails, spread evenly over the trajectory
  int thumbnail_width = 320;           // pixels; the height keeps the aspect ratio
  int jpeg_quality = 75;               // 1-100
  size_t max_image_bytes = 8'000'000;  // all thumbnails together, before base64
  void Check() const;                  // throws std::invalid_argument
};

// Where the page's data comes from besides OUT_DIR itself.
struct ViewerSources {
  std::filesystem::path reference;  // a reference surface (PLY) for the error colouring; optional
  bool sequence_reference = true;   // without `reference`: the sequence's surface.ply, if any
  std::filesystem::path gt;         // ground truth (TUM or KITTI); else the sequence's own
  std::filesystem::path sequence;   // the run's input; empty: the one summary.json names
  bool images = true;               // camera thumbnails from the sequence
};

struct Thumbnail {
  size_t pose = 0;   // index into ViewerData::estimate
  std::string jpeg;  // encoded bytes
};

// Everything the page shows.
struct ViewerData {
  std::string title;
  io::PointCloud map;           // colours and the "confidence" extra field when present
  std::vector<float> error;     // per map point, metres to the reference; empty without one
  size_t map_points_total = 0;  // before decimation
  io::Trajectory estimate;
  std::vector<size_t> frame_of_pose;             // sequence frame index of each estimate pose
  std::vector<uint8_t> keyframe;                 // 1 for poses of keyframes; empty when unknown
  std::vector<geometry::Vec3> gt;                // ground-truth positions in the estimate's frame
  std::vector<std::pair<size_t, size_t>> loops;  // pose index pairs
  std::optional<geometry::PinholeCamera> camera;
  std::vector<Thumbnail> images;
  nlohmann::json info;  // figures shown in the panel (from summary.json)
};

// Indices of at most max_points points out of n by an even stride (all when n <= max_points).
std::vector<size_t> DecimationIndices(size_t n, size_t max_points);
// Keeps the points (and their per-point fields) at `indices`.
io::PointCloud SelectPoints(const io::PointCloud& cloud, const std::vector<size_t>& indices);

// RFC 4648 base64 with padding.
std::string Base64(std::string_view bytes);

// Reads OUT_DIR: map.ply, trajectory.tum (else trajectory_online.tum, as during a run),
// frames.csv, loops.csv, summary.json; each one absent leaves its part of the page empty. Throws
// io::IoError for malformed files.
ViewerData LoadRunOutputs(const std::filesystem::path& out_dir, const ViewerSources& sources,
                          const ViewerOptions& options);

// The page.
std::string RenderViewerHtml(const ViewerData& data);

// LoadRunOutputs + RenderViewerHtml, written to `file` through a temporary file and a rename, so
// that a browser never reads half a page. Returns the page's size in bytes.
size_t WriteViewer(const std::filesystem::path& out_dir, const std::filesystem::path& file,
                   const ViewerSources& sources, const ViewerOptions& options);

}  // namespace hsdslam::viewer
