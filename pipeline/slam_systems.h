// The three systems behind the SequenceRunner's interface: sparse (ORB-SLAM3-style), dense
// (ElasticFusion-style, no loops) and hybrid. Each adapter owns its system, maps its per-frame
// result to a FrameStatus and frames.csv columns, and writes its own files (map, keyframes,
// loops) and summary fields. The systems' own headers know nothing of the runner.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "dense/dense_slam.h"
#include "io/sequence.h"
#include "pipeline/hybrid_slam.h"
#include "pipeline/sequence_runner.h"
#include "sparse/orb_extractor.h"
#include "sparse/sparse_slam.h"
#include "sparse/vocabulary.h"

namespace hsdslam::pipeline {

struct VocabularyChoice {
  std::shared_ptr<const sparse::Vocabulary> vocabulary;
  std::string origin;  // the file, or which frames it was trained on
  double ms = 0;
};

// The vocabulary in `file` when given, else one trained on the grey images of the first
// `train_frames` frames from `first` (at most up to `end`).
VocabularyChoice LoadOrTrainVocabulary(const std::string& file, const io::Sequence& seq,
                                       size_t first, size_t end, size_t train_frames,
                                       const sparse::OrbExtractorOptions& orb);

// Trust in depth for the sparse BA (SparseSlamOptions::depth_weight) by depth source name.
double DefaultDepthWeight(const std::string& depth_source);
// The keypoint depth-edge test (SparseSlamOptions::depth_edge_threshold) by depth source name:
// on for network-like depth (network, predicted, file), off for measured depth.
double DefaultDepthEdge(const std::string& depth_source);

// Sparse tracking states of the runner's statuses: OK (relocalisation when that is how it got
// there) or lost (not initialised, recently lost, lost).
FrameStatus SparseFrameStatus(const sparse::FrameResult& r);

class SparseSystem : public SlamSystem {
 public:
  SparseSystem(const geometry::PinholeCamera& camera, double baseline, VocabularyChoice vocabulary,
               const sparse::SparseSlamOptions& options);
  std::vector<std::string> Columns() const override;
  FrameReport Process(const io::Frame& frame, const cv::Mat& depth) override;
  // The frame's ORB features (sparse::SparseSlam::Prepare), computed on the runner's loading
  // thread.
  std::any Prepare(const io::Frame& frame, const cv::Mat& depth) const override;
  FrameReport ProcessPrepared(const io::Frame& frame, const cv::Mat& depth,
                              std::any prepared) override;
  void Finish() override { slam_.Finish(); }
  std::vector<FinalPose> FinalTrajectory() const override;
  void WriteOutputs(const std::filesystem::path& out, nlohmann::json* summary) const override;
  void SaveMap(const std::filesystem::path& dir) const override;
  void LoadMap(const std::filesystem::path& dir, bool localize) override;
  const sparse::SparseSlam& slam() const { return slam_; }

 private:
  FrameReport Report(const sparse::FrameResult& r);

  sparse::SparseSlamOptions options_;
  VocabularyChoice vocabulary_;
  sparse::SparseSlam slam_;
  std::map<std::string, size_t> states_;
  double track_total_ms_ = 0;
  size_t tracked_frames_ = 0;
};

struct RenderOutputs {
  bool enabled = true;  // render_final.png (last pose) and render_birdseye.png
};

class DenseSystem : public SlamSystem {
 public:
  DenseSystem(const geometry::PinholeCamera& camera, const dense::DenseSlamOptions& options,
              RenderOutputs render = {});
  std::vector<std::string> Columns() const override;
  FrameReport Process(const io::Frame& frame, const cv::Mat& depth) override;
  void Finish() override {}
  std::vector<FinalPose> FinalTrajectory() const override { return poses_; }
  void WriteOutputs(const std::filesystem::path& out, nlohmann::json* summary) const override;
  void SaveMap(const std::filesystem::path& dir) const override;

 private:
  dense::DenseSlam slam_;
  RenderOutputs render_;
  std::vector<FinalPose> poses_;
  std::vector<double> t_track_, t_fuse_, t_pred_, t_total_;
  size_t tracked_ = 0, repeated_ = 0, frames_ = 0;
  std::map<std::string, size_t> inits_;
};

class HybridSystem : public SlamSystem {
 public:
  // `seq` (outliving this) gives the ground truth the sparse trajectory is evaluated against.
  HybridSystem(const io::Sequence& seq, double baseline, VocabularyChoice vocabulary,
               const HybridSlamOptions& options, RenderOutputs render = {});
  std::vector<std::string> Columns() const override;
  FrameReport Process(const io::Frame& frame, const cv::Mat& depth) override;
  // The sparse side's ORB features (HybridSlam::PrepareSparse) on the runner's loading thread.
  std::any Prepare(const io::Frame& frame, const cv::Mat& depth) const override;
  FrameReport ProcessPrepared(const io::Frame& frame, const cv::Mat& depth,
                              std::any prepared) override;
  void Finish() override { slam_.Finish(); }
  std::vector<FinalPose> FinalTrajectory() const override;
  void WriteOutputs(const std::filesystem::path& out, nlohmann::json* summary) const override;
  void SaveMap(const std::filesystem::path& dir) const override;
  void LoadMap(const std::filesystem::path& dir, bool localize) override;
  const HybridSlam& slam() const { return slam_; }

 private:
  FrameReport Report(const io::Frame& frame, const HybridFrameResult& r);

  const io::Sequence& seq_;
  VocabularyChoice vocabulary_;
  HybridSlam slam_;
  RenderOutputs render_;
  std::map<size_t, FrameStatus> status_;  // by frame index
  std::map<std::string, size_t> reasons_;
  std::map<std::string, size_t> local_loops_;  // dense local-loop outcomes
  std::map<std::string, size_t> sources_, states_;
  std::vector<double> t_sparse_, t_dense_, t_total_;
};

}  // namespace hsdslam::pipeline
