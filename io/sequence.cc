#include "io/sequence.h"

#include <algorithm>

#include "io/error.h"
#include "io/kitti_odometry.h"
#include "io/kitti_raw.h"
#include "io/seven_scenes.h"
#include "io/tum_rgbd.h"

namespace hsdslam::io {

Frame Sequence::LoadFrame(size_t i, const FrameRequest& request) const {
  Frame f = LoadFrame(i);
  if (!request.right) f.right.release();
  if (!request.depth) f.depth.release();
  return f;
}

namespace fs = std::filesystem;

std::string ChannelName(Channel c) {
  switch (c) {
    case Channel::kColor:
      return "color";
    case Channel::kRight:
      return "right";
    case Channel::kDepth:
      return "depth";
    case Channel::kLidar:
      return "lidar";
    case Channel::kGroundTruth:
      return "ground_truth";
    case Channel::kGroundTruthDepth:
      return "ground_truth_depth";
  }
  return "unknown";
}

bool Sequence::Has(Channel c) const {
  const std::vector<Channel> channels = Channels();
  return std::find(channels.begin(), channels.end(), c) != channels.end();
}

std::unique_ptr<Sequence> OpenSequence(const fs::path& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw IoError(path, "dataset path does not exist");
  if (!fs::is_directory(path, ec)) throw IoError(path, "dataset path is not a folder");
  if (LooksLikeKittiOdometrySequence(path)) return OpenKittiOdometry(path);
  // A KITTI odometry root is usable only when the choice of sequence is unambiguous.
  if (fs::is_directory(path / "sequences", ec)) {
    std::vector<fs::path> sequences;
    for (fs::directory_iterator it(path / "sequences", ec), end; !ec && it != end;
         it.increment(ec)) {
      if (LooksLikeKittiOdometrySequence(it->path())) sequences.push_back(it->path());
    }
    if (sequences.size() == 1) return OpenKittiOdometry(sequences.front());
    if (sequences.size() > 1) {
      std::sort(sequences.begin(), sequences.end());
      std::string what = "KITTI odometry root holds " + std::to_string(sequences.size());
      what += " sequences (";
      for (size_t i = 0; i < sequences.size(); ++i) {
        if (i > 0) what += ' ';
        what += sequences[i].filename().string();
      }
      what += "); pass one of them, e.g. ";
      what += sequences.front().string();
      throw IoError(path, what);
    }
  }
  if (LooksLikeKittiRawDrive(path)) return OpenKittiRaw(path);
  if (LooksLikeTumRgbd(path)) return OpenTumRgbd(path);
  if (LooksLikeSevenScenes(path)) return OpenSevenScenes(path);
  throw IoError(path,
                "no known dataset format; looked for a KITTI odometry sequence (image_0/ or "
                "image_2/ with calib.txt), a KITTI odometry root (sequences/ with exactly one "
                "sequence), a KITTI raw drive (image_00/data ... with calib files), a TUM RGB-D "
                "folder (rgb.txt) and a 7-Scenes folder (frame-XXXXXX.color.jpg)");
}

double GroundTruthPathLength(const Sequence& seq) {
  double length = 0.0;
  std::optional<geometry::Vec3> previous;
  for (size_t i = 0; i < seq.NumFrames(); ++i) {
    const auto T = seq.GroundTruth(i);
    if (!T) continue;
    if (previous) length += (T->Translation() - *previous).norm();
    previous = T->Translation();
  }
  return length;
}

}  // namespace hsdslam::io
