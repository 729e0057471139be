// Training samples of train-depth: consecutive frame triplets (previous, target, next) of
// KITTI-layout sequences (or any format io::OpenSequence reads), resized to the network size and
// held in memory with their intrinsics, poses and reference depth where a loss needs them.
#pragma once

#include <Eigen/Core>
#include <cstddef>
#include <filesystem>
#include <functional>
#include <opencv2/core.hpp>
#include <vector>

#include "geometry/se3.h"

namespace hsdslam::train {

struct TripletDataOptions {
  std::vector<std::filesystem::path> sequences;
  int height = 96, width = 320;  // network input size
  int gap = 1;                   // frames between a target and its neighbours
  size_t max_frames = 0;         // per sequence, 0 = all
  bool need_poses = false;       // known poses (no pose network)
  bool need_depth = false;       // supervision from exact depth or LiDAR-derived depth maps
  // Throws std::invalid_argument naming the bad option.
  void Check() const;
};

struct SequenceFrames {
  std::filesystem::path root;
  std::vector<cv::Mat> images;                      // CV_8UC3 BGR at the network size
  std::vector<cv::Mat> depths;                      // CV_32FC1 metres, 0 = none (need_depth only)
  std::vector<geometry::SE3> T_world_cam;           // need_poses only
  Eigen::Matrix3d K = Eigen::Matrix3d::Identity();  // at the network size
};

struct Triplet {
  size_t sequence = 0;
  size_t prev = 0, target = 0, next = 0;  // frame indices in that sequence
};

struct TripletData {
  std::vector<SequenceFrames> sequences;
  std::vector<Triplet> triplets;
};

// Reads every sequence. Throws io::IoError naming the sequence (and frame) when it lacks what the
// options need (poses, depth), when its frames change size, or when it has fewer than 3 frames.
TripletData LoadTriplets(const TripletDataOptions& options,
                         const std::function<void(size_t done, size_t total)>& progress = {});

// Adds in-memory frames (tests, callers with their own data) as one sequence of triplets.
void AddSequence(TripletData& data, SequenceFrames frames, int gap = 1);

}  // namespace hsdslam::train
