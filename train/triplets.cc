#include "train/triplets.h"

#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <string>

#include "io/error.h"
#include "io/sequence.h"

namespace hsdslam::train {
namespace {

// Reference depth of frame i: the dataset's own depth map, else its ground-truth depth (KITTI
// depth PNGs, projected LiDAR); resized with nearest neighbours so sparse maps stay sparse.
cv::Mat LoadReferenceDepth(const io::Sequence& seq, const io::Frame& frame, size_t i,
                           const cv::Size& size) {
  cv::Mat depth = frame.depth;
  if (depth.empty()) {
    if (auto gt = seq.LoadGroundTruthDepth(i)) depth = *gt;
  }
  if (depth.empty()) {
    throw io::IoError(seq.Root(),
                      "frame " + seq.FrameName(i) +
                          " has no depth map, needed by the supervised and scale-bias losses");
  }
  cv::Mat out;
  cv::resize(depth, out, size, 0, 0, cv::INTER_NEAREST);
  return out;
}

void CheckChannels(const io::Sequence& seq, const TripletDataOptions& o) {
  if (o.need_poses && !seq.Has(io::Channel::kGroundTruth)) {
    throw io::IoError(seq.Root(),
                      "has no ground-truth poses (poses/NN.txt), needed for known "
                      "poses; train with the pose network instead");
  }
  if (o.need_depth && !seq.Has(io::Channel::kDepth) && !seq.Has(io::Channel::kGroundTruthDepth)) {
    throw io::IoError(seq.Root(),
                      "has no depth maps (depth/ or LiDAR ground truth), needed by "
                      "the supervised and scale-bias losses; switch them off");
  }
  if (seq.NumFrames() < static_cast<size_t>(2 * o.gap + 1)) {
    throw io::IoError(seq.Root(), "has " + std::to_string(seq.NumFrames()) +
                                      " frames, fewer than one triplet needs");
  }
}

SequenceFrames ReadSequence(const io::Sequence& seq, const TripletDataOptions& o,
                            const std::function<void()>& tick) {
  CheckChannels(seq, o);
  const size_t n = o.max_frames > 0 ? std::min(o.max_frames, seq.NumFrames()) : seq.NumFrames();
  const geometry::PinholeCamera cam = seq.Camera();
  const cv::Size net(o.width, o.height);
  SequenceFrames out;
  out.root = seq.Root();
  out.K = cam.K();
  out.K.row(0) *= static_cast<double>(o.width) / cam.width();
  out.K.row(1) *= static_cast<double>(o.height) / cam.height();
  for (size_t i = 0; i < n; ++i) {
    const io::Frame frame = seq.LoadFrame(i, io::FrameRequest{false, o.need_depth});
    cv::Mat bgr = frame.color;
    if (bgr.empty()) cv::cvtColor(frame.gray, bgr, cv::COLOR_GRAY2BGR);
    if (bgr.cols != cam.width() || bgr.rows != cam.height()) {
      throw io::IoError(seq.Root(), "frame " + seq.FrameName(i) + " is " +
                                        std::to_string(bgr.cols) + "x" + std::to_string(bgr.rows) +
                                        ", the camera " + std::to_string(cam.width()) + "x" +
                                        std::to_string(cam.height()));
    }
    cv::Mat small;
    cv::resize(bgr, small, net, 0, 0, cv::INTER_AREA);
    out.images.push_back(small);
    if (o.need_depth) out.depths.push_back(LoadReferenceDepth(seq, frame, i, net));
    if (o.need_poses) out.T_world_cam.push_back(*seq.GroundTruth(i));
    if (tick) tick();
  }
  return out;
}

}  // namespace

void TripletDataOptions::Check() const {
  if (sequences.empty()) throw std::invalid_argument("train-depth: no sequence given (--data)");
  if (height <= 0 || width <= 0) throw std::invalid_argument("train-depth: size must be positive");
  if (gap < 1) throw std::invalid_argument("train-depth: gap must be >= 1");
}

void AddSequence(TripletData& data, SequenceFrames frames, int gap) {
  const size_t g = static_cast<size_t>(gap);
  const size_t seq = data.sequences.size();
  for (size_t t = g; t + g < frames.images.size(); ++t)
    data.triplets.push_back({seq, t - g, t, t + g});
  data.sequences.push_back(std::move(frames));
}

TripletData LoadTriplets(const TripletDataOptions& options,
                         const std::function<void(size_t, size_t)>& progress) {
  options.Check();
  std::vector<std::unique_ptr<io::Sequence>> seqs;
  size_t total = 0;
  for (const auto& path : options.sequences) {
    seqs.push_back(io::OpenSequence(path));
    total += options.max_frames > 0 ? std::min(options.max_frames, seqs.back()->NumFrames())
                                    : seqs.back()->NumFrames();
  }
  TripletData data;
  size_t done = 0;
  for (const auto& seq : seqs) {
    AddSequence(data,
                ReadSequence(*seq, options,
                             [&] {
                               if (progress) progress(++done, total);
                             }),
                options.gap);
  }
  return data;
}

}  // namespace hsdslam::train
