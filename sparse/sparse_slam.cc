#include "sparse/sparse_slam.h"

#include <chrono>
#include <cmath>
#include <stdexcept>

#include "sparse/map_io.h"

namespace hsdslam::sparse {

void SparseSlamOptions::Check() const {
  orb.Check();
  tracking.Check();
  mapping.Check();
  loops.Check();
  if (!(th_depth > 0)) throw std::invalid_argument("sparse: th_depth must be > 0");
  if (!(virtual_bf > 0)) throw std::invalid_argument("sparse: virtual_bf must be > 0");
  if (!(depth_weight > 0)) throw std::invalid_argument("sparse: depth_weight must be > 0");
  if (ba_lag_frames < 1) throw std::invalid_argument("sparse: ba_lag_frames must be >= 1");
  if (mapping.staged) {
    throw std::invalid_argument("sparse: mapping.staged follows ba_lag_frames; do not set it");
  }
  // loops.deterministic follows `deterministic`; its default (true) is overridden, but a false
  // asked for beside a deterministic tracker contradicts it.
  if (deterministic && !loops.deterministic) {
    throw std::invalid_argument(
        "sparse: loops.deterministic follows deterministic; set deterministic = false instead");
  }
  if (!(depth_edge_threshold >= 0)) {
    throw std::invalid_argument("sparse: depth_edge_threshold must be >= 0");
  }
}

SparseSlam::SparseSlam(const geometry::PinholeCamera& camera, double baseline,
                       std::shared_ptr<const Vocabulary> vocabulary,
                       const SparseSlamOptions& options)
    : options_(options), vocabulary_(std::move(vocabulary)) {
  options_.Check();
  if (!vocabulary_ || vocabulary_->Empty()) {
    throw std::invalid_argument("sparse: the vocabulary is empty");
  }
  extractor_ = std::make_unique<OrbExtractor>(options_.orb);
  calib_ = Calibration::Create(camera, baseline > 0 ? baseline : options_.virtual_bf / camera.fx(),
                               options_.th_depth, *extractor_, options_.depth_edge_threshold,
                               options_.depth_weight);
  map_ = std::make_unique<Map>();
  database_ = std::make_unique<KeyFrameDatabase>();
  options_.mapping.staged =
      options_.deterministic && !options_.mapping.synchronous && options_.ba_lag_frames > 1;
  local_mapping_ = std::make_unique<LocalMapping>(options_.mapping, *map_, *database_);
  options_.loops.deterministic = options_.deterministic;
  loop_closing_ = std::make_unique<LoopClosing>(options_.loops, *map_, *database_);
  loop_closing_->SetLocalMapping(local_mapping_.get());
  local_mapping_->SetKeyFrameObserver(
      [this](const std::shared_ptr<KeyFrame>& kf) { loop_closing_->InsertKeyFrame(kf); });
  // Tracking waits for the whole back end here, so nothing writes the map while the BA solves:
  // the loop closer detects on it meanwhile, on the second core.
  if (options_.deterministic && !options_.mapping.staged && options_.loop_detection_beside_ba) {
    local_mapping_->SetDetectionHooks(
        {[this](const std::shared_ptr<KeyFrame>& kf) { loop_closing_->BeginKeyFrame(kf); },
         [this] { loop_closing_->WaitForDetection(); }});
  }
  tracking_ = std::make_unique<Tracking>(options_.tracking, vocabulary_, *map_, *database_,
                                         *local_mapping_);
}

SparseSlam::~SparseSlam() {
  if (local_mapping_) local_mapping_->Shutdown();
  if (loop_closing_) loop_closing_->Shutdown();
}

FrameResult SparseSlam::ProcessFrame(const cv::Mat& gray, const cv::Mat& depth, size_t index,
                                     double timestamp) {
  return ProcessFrame(Prepare(gray, depth, index, timestamp));
}

PreparedFrame SparseSlam::Prepare(const cv::Mat& gray, const cv::Mat& depth, size_t index,
                                  double timestamp) const {
  const auto t0 = std::chrono::steady_clock::now();
  if (gray.empty() || gray.type() != CV_8UC1) {
    throw std::invalid_argument("sparse: frame " + std::to_string(index) +
                                ": the grey image must be a non-empty CV_8UC1 image");
  }
  if (gray.cols != calib_->camera.width() || gray.rows != calib_->camera.height()) {
    throw std::invalid_argument("sparse: frame " + std::to_string(index) + " is " +
                                std::to_string(gray.cols) + "x" + std::to_string(gray.rows) +
                                " but the camera is " + std::to_string(calib_->camera.width()) +
                                "x" + std::to_string(calib_->camera.height()));
  }
  PreparedFrame p;
  p.index = index;
  p.timestamp = timestamp;
  if (depth.empty()) p.warnings.push_back("no depth map: monocular observations only");
  std::string warning;
  p.features = ExtractFeatures(gray, depth, *extractor_, calib_, &warning);
  if (!warning.empty()) p.warnings.push_back(warning);
  if (p.features->N() < 50) {
    p.warnings.push_back("only " + std::to_string(p.features->N()) +
                         " features (black, saturated or textureless image?)");
  }
  p.extract_ms =
      std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  return p;
}

FrameResult SparseSlam::ProcessFrame(PreparedFrame frame) {
  const auto t0 = std::chrono::steady_clock::now();
  auto ms_since = [](std::chrono::steady_clock::time_point t) {
    return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t).count();
  };
  FrameResult r;
  r.index = frame.index;
  r.timestamp = frame.timestamp;
  const double timestamp = frame.timestamp;
  if (!std::isfinite(timestamp)) {
    r.warnings.push_back("timestamp is not finite");
  } else if (last_timestamp_ && timestamp <= *last_timestamp_) {
    r.warnings.push_back("timestamp " + std::to_string(timestamp) + " does not advance (previous " +
                         std::to_string(*last_timestamp_) + ")");
  }
  if (std::isfinite(timestamp)) last_timestamp_ = timestamp;
  r.warnings.insert(r.warnings.end(), frame.warnings.begin(), frame.warnings.end());
  r.num_features = static_cast<int>(frame.features->N());
  r.extract_ms = frame.extract_ms;
  if (options_.deterministic) {
    const auto t_wait = std::chrono::steady_clock::now();
    WaitForBackEnd(frame.index);
    r.mapping_ms = ms_since(t_wait);
  }

  const TrackResult t = tracking_->Track(std::move(frame.features), frame.index, timestamp);
  r.state = t.state;
  r.T_world_cam = t.T_world_cam;
  r.inliers = t.inliers;
  r.method = t.method;
  r.track_ms = t.times.track_ms;
  r.local_map_ms = t.times.local_map_ms;
  r.keyframe_ms = t.times.keyframe_ms;
  if (t.new_keyframe) {
    r.keyframe = true;
    const auto t1 = std::chrono::steady_clock::now();
    if (pending_ba_frame_) {  // one keyframe in the back end at a time keeps the order fixed
      CompleteBackEnd();
      r.mapping_ms += ms_since(t1);
    }
    local_mapping_->InsertKeyFrame(t.new_keyframe);
    if (options_.mapping.staged) pending_ba_frame_ = frame.index;
    if (options_.mapping.synchronous) r.mapping_ms += ms_since(t1);
  }
  r.total_ms = r.extract_ms + ms_since(t0);
  return r;
}

void SparseSlam::WaitForBackEnd(size_t index) {
  const bool lagging = pending_ba_frame_ && index < *pending_ba_frame_ + options_.ba_lag_frames;
  if (lagging) {
    local_mapping_->WaitUntilMapUpdated();
    loop_closing_->WaitUntilIdle();
  } else {
    CompleteBackEnd();
  }
  // Read after the waits: the loop closer may just have finished a loop.
  const std::optional<size_t> loop_frame = loop_closing_->PendingGlobalBAFrame();
  if (loop_frame && index >= *loop_frame + options_.global_ba_merge_frames) {
    if (lagging) CompleteBackEnd();  // a pending local BA would overwrite the merged poses
    loop_closing_->MergeGlobalBA();
  }
}

void SparseSlam::CompleteBackEnd() {
  local_mapping_->WaitUntilIdle();
  loop_closing_->WaitUntilIdle();
  pending_ba_frame_.reset();
}

void SparseSlam::SaveMap(const std::filesystem::path& file) const {
  std::lock_guard<std::mutex> lock(map_->mutex());
  SaveSparseMap(file, *map_, *calib_, *vocabulary_);
}

void SparseSlam::LoadMap(const std::filesystem::path& file, bool localize) {
  CompleteBackEnd();
  std::lock_guard<std::mutex> lock(map_->mutex());
  if (map_->NumKeyFrames() > 0 || !tracking_->records().empty()) {
    throw std::logic_error("sparse: LoadMap needs a system that has processed no frame");
  }
  LoadSparseMap(file, calib_, *vocabulary_, map_.get(), database_.get());
  tracking_->StartInLoadedMap(localize);
}

void SparseSlam::Finish() {
  CompleteBackEnd();
  loop_closing_->MergeGlobalBA();
}

void SparseSlam::SetLoopObserver(LoopClosing::Observer observer) {
  loop_closing_->SetLoopObserver(std::move(observer));
}

std::vector<KeyFramePose> SparseSlam::KeyFramePoses() const {
  std::lock_guard<std::mutex> lock(map_->mutex());
  std::vector<KeyFramePose> out;
  for (const auto& kf : map_->KeyFrames()) {
    out.push_back({kf->id(), kf->frame_index(), kf->timestamp(), kf->T_world_cam()});
  }
  return out;
}

std::vector<TrajectoryEntry> SparseSlam::Trajectory() const {
  std::lock_guard<std::mutex> lock(map_->mutex());
  std::vector<TrajectoryEntry> out;
  for (const auto& rec : tracking_->records()) {
    auto T = map_->ResolveRelativePose(rec.reference_kf_id, rec.T_cam_ref);
    if (!T) continue;
    out.push_back({rec.index, rec.timestamp, *T, !rec.lost});
  }
  return out;
}

std::vector<Eigen::Vector3d> SparseSlam::MapPointPositions() const {
  std::lock_guard<std::mutex> lock(map_->mutex());
  std::vector<Eigen::Vector3d> out;
  for (const auto& mp : map_->MapPoints()) out.push_back(mp->position());
  return out;
}

size_t SparseSlam::NumKeyFrames() const {
  std::lock_guard<std::mutex> lock(map_->mutex());
  return map_->NumKeyFrames();
}

size_t SparseSlam::NumMapPoints() const {
  std::lock_guard<std::mutex> lock(map_->mutex());
  return map_->NumMapPoints();
}

}  // namespace hsdslam::sparse
