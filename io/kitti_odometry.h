// Reader for the KITTI odometry benchmark layout: sequences/NN/{image_0..3, calib.txt, times.txt},
// ground truth in poses/NN.txt beside sequences/, plus the optional channels our renderer writes
// (depth/NNNNNN.png for image_2, velodyne/NNNNNN.bin).
#pragma once

#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "geometry/se3.h"
#include "io/sequence.h"

namespace hsdslam::io {

// True when `dir` holds image_0/ or image_2/ and a calib.txt.
bool LooksLikeKittiOdometrySequence(const std::filesystem::path& dir);

// `path` is a sequence folder, or a dataset root whose sequences/ holds exactly one sequence
// (otherwise an IoError lists the sequences found). Throws IoError naming the file on bad input.
std::unique_ptr<Sequence> OpenKittiOdometry(const std::filesystem::path& path);

// Shared with the KITTI raw reader.
// A rectified KITTI projection P = K [I | t]: t is the offset of that camera from the reference
// rectified camera (cam0), p_cam = p_ref + t.
struct RectifiedProjection {
  Eigen::Matrix3d K = Eigen::Matrix3d::Identity();
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
  // T_cam_ref: maps reference-camera points into this camera.
  geometry::SE3 T_cam_ref() const { return geometry::SE3(geometry::SO3(), t); }
};
// Throws IoError(file, line) when P is not of the form K [I | t] with positive focal lengths.
RectifiedProjection DecomposeRectifiedProjection(const Eigen::Matrix<double, 3, 4>& P,
                                                 const std::filesystem::path& file, size_t line);

// Parses whitespace-separated finite numbers; IoError(file, line) on anything else.
std::vector<double> ParseNumberList(const std::string& text, const std::filesystem::path& file,
                                    size_t line);

// Sorted stems of the .png files in `dir` (IoError naming `dir` when there are none).
std::vector<std::string> ListPngStems(const std::filesystem::path& dir);

}  // namespace hsdslam::io
