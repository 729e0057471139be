#include "train/trainer.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <sstream>
#include <stdexcept>

#include "io/error.h"
#include "train/losses.h"

namespace hsdslam::train {
namespace F = torch::nn::functional;
namespace fs = std::filesystem;

struct Trainer::Batch {
  torch::Tensor target, prev, next;      // N x 3 x H x W RGB in [0, 1]
  torch::Tensor K;                       // N x 3 x 3 at the network size
  torch::Tensor T_prev_tgt, T_next_tgt;  // known poses (N x 4 x 4), undefined without
  torch::Tensor depth;                   // N x 1 x H x W reference, undefined without
};

namespace {

torch::Tensor ImageTensor(const cv::Mat& bgr) {
  cv::Mat rgb;
  cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  cv::Mat f;
  rgb.convertTo(f, CV_32FC3, 1.0 / 255.0);
  return torch::from_blob(f.data, {f.rows, f.cols, 3}, torch::kFloat).permute({2, 0, 1}).clone();
}

torch::Tensor MatrixTensor(const Eigen::MatrixXd& m) {
  torch::Tensor t = torch::empty({m.rows(), m.cols()}, torch::kFloat);
  for (int r = 0; r < m.rows(); ++r) {
    for (int c = 0; c < m.cols(); ++c) t[r][c] = static_cast<float>(m(r, c));
  }
  return t;
}

torch::Tensor Resize(const torch::Tensor& t, int64_t h, int64_t w) {
  return F::interpolate(t, F::InterpolateFuncOptions()
                               .size(std::vector<int64_t>{h, w})
                               .mode(torch::kBilinear)
                               .align_corners(false));
}

torch::Tensor ScaleK(const torch::Tensor& K, double s) {
  torch::Tensor k = K.clone();
  k.slice(1, 0, 2) *= s;
  return k;
}

}  // namespace

void TrainOptions::Check() const {
  if (height <= 0 || width <= 0 || height % kSizeMultiple != 0 || width % kSizeMultiple != 0) {
    throw std::invalid_argument("train-depth: size " + std::to_string(height) + "x" +
                                std::to_string(width) + " must be positive multiples of " +
                                std::to_string(kSizeMultiple));
  }
  if (!(min_depth > 0) || !(max_depth > min_depth) || !(initial_depth > min_depth) ||
      !(initial_depth < max_depth)) {
    throw std::invalid_argument("train-depth: need 0 < min_depth < initial_depth < max_depth");
  }
  if (batch < 1 || epochs < 1 || max_steps < 0) {
    throw std::invalid_argument("train-depth: batch and epochs must be >= 1, max_steps >= 0");
  }
  if (!(learning_rate > 0) || !(stddev > 0)) {
    throw std::invalid_argument("train-depth: learning rate and stddev must be > 0");
  }
  const LossWeights& w = loss;
  for (double v : {w.photometric, w.smoothness, w.consistency, w.feature_metric, w.feature_dis,
                   w.feature_cvt, w.supervised, w.scale_bias}) {
    if (!(v >= 0) || !std::isfinite(v))
      throw std::invalid_argument("train-depth: loss weights must be >= 0");
  }
  if (!(w.scale_bias_range > 0)) {
    throw std::invalid_argument("train-depth: the scale-bias range must be > 0");
  }
  if (w.photometric + w.supervised + w.feature_metric <= 0) {
    throw std::invalid_argument(
        "train-depth: photometric, feature-metric and supervised losses are "
        "all off; nothing would train the depth");
  }
}

Trainer::Trainer(TrainOptions options, const TripletData& data)
    : options_(std::move(options)), data_(data) {
  options_.Check();
  if (data_.triplets.empty()) throw std::invalid_argument("train-depth: no triplets to train on");
  for (const auto& s : data_.sequences) {
    const cv::Size size = s.images.front().size();
    if (size != cv::Size(options_.width, options_.height)) {
      throw std::invalid_argument(s.root.string() + ": frames are " + std::to_string(size.width) +
                                  "x" + std::to_string(size.height) + ", the network " +
                                  std::to_string(options_.width) + "x" +
                                  std::to_string(options_.height));
    }
    if (options_.pose == PoseSource::kKnown && s.T_world_cam.size() != s.images.size()) {
      throw std::invalid_argument(s.root.string() + ": no poses for known-pose training");
    }
    if (options_.loss.NeedsReferenceDepth() && s.depths.size() != s.images.size()) {
      throw std::invalid_argument(s.root.string() +
                                  ": no depth maps for the supervised and scale-bias losses");
    }
  }
  if (options_.threads > 0) torch::set_num_threads(options_.threads);
  // The initial weights depend on the seed only.
  torch::manual_seed(options_.seed);
  depth_ = DepthNet();
  {
    const double lo = 1.0 / options_.max_depth, hi = 1.0 / options_.min_depth;
    const double s0 = (1.0 / options_.initial_depth - lo) / (hi - lo);
    torch::NoGradGuard no_grad;
    for (auto& head : depth_->disp_head) head->conv->bias.fill_(std::log(s0 / (1 - s0)));
  }
  std::vector<torch::Tensor> params = depth_->parameters();
  if (options_.pose == PoseSource::kNetwork) {
    pose_ = PoseNet();
    for (auto& p : pose_->parameters()) params.push_back(p);
  }
  if (options_.loss.feature_metric > 0) {
    features_ = FeatureNet();
    for (auto& p : features_->parameters()) params.push_back(p);
  }
  optimizer_ = std::make_unique<torch::optim::Adam>(
      params, torch::optim::AdamOptions(options_.learning_rate));
}

int64_t Trainer::StepsPerEpoch() const {
  const auto n = static_cast<int64_t>(data_.triplets.size());
  return (n + options_.batch - 1) / options_.batch;
}

int64_t Trainer::TotalSteps() const {
  const int64_t all = StepsPerEpoch() * options_.epochs;
  return options_.max_steps > 0 ? std::min(all, options_.max_steps) : all;
}

std::vector<size_t> Trainer::BatchIndices(int64_t step) const {
  const int64_t epoch = step / StepsPerEpoch(), k = step % StepsPerEpoch();
  std::vector<size_t> order(data_.triplets.size());
  std::iota(order.begin(), order.end(), size_t{0});
  std::mt19937_64 rng(options_.seed * 1000003ULL + static_cast<uint64_t>(epoch));
  std::shuffle(order.begin(), order.end(), rng);
  const size_t begin = static_cast<size_t>(k * options_.batch);
  const size_t end = std::min(order.size(), begin + static_cast<size_t>(options_.batch));
  return {order.begin() + static_cast<std::ptrdiff_t>(begin),
          order.begin() + static_cast<std::ptrdiff_t>(end)};
}

Trainer::Batch Trainer::MakeBatch(const std::vector<size_t>& triplets) const {
  std::vector<torch::Tensor> tgt, prev, next, K, Tp, Tn, depth;
  for (size_t i : triplets) {
    const Triplet& t = data_.triplets[i];
    const SequenceFrames& s = data_.sequences[t.sequence];
    tgt.push_back(ImageTensor(s.images[t.target]));
    prev.push_back(ImageTensor(s.images[t.prev]));
    next.push_back(ImageTensor(s.images[t.next]));
    K.push_back(MatrixTensor(s.K));
    if (!s.T_world_cam.empty()) {
      const geometry::SE3& T_w_t = s.T_world_cam[t.target];
      Tp.push_back(MatrixTensor((s.T_world_cam[t.prev].Inverse() * T_w_t).Matrix()));
      Tn.push_back(MatrixTensor((s.T_world_cam[t.next].Inverse() * T_w_t).Matrix()));
    }
    if (!s.depths.empty()) {
      const cv::Mat& d = s.depths[t.target];
      depth.push_back(torch::from_blob(d.data, {1, d.rows, d.cols}, torch::kFloat).clone());
    }
  }
  Batch b;
  b.target = torch::stack(tgt);
  b.prev = torch::stack(prev);
  b.next = torch::stack(next);
  b.K = torch::stack(K);
  if (Tp.size() == triplets.size()) {
    b.T_prev_tgt = torch::stack(Tp);
    b.T_next_tgt = torch::stack(Tn);
  }
  if (depth.size() == triplets.size()) b.depth = torch::stack(depth);
  return b;
}

torch::Tensor Trainer::Normalise(const torch::Tensor& rgb) const {
  return (rgb - options_.mean) / options_.stddev;
}

std::pair<torch::Tensor, torch::Tensor> Trainer::SourcePoses(const Batch& b) {
  if (options_.pose == PoseSource::kKnown) return {b.T_prev_tgt, b.T_next_tgt};
  const torch::Tensor t = Normalise(b.target);
  return {PoseVectorToMatrix(pose_->forward(torch::cat({Normalise(b.prev), t}, 1))),
          PoseVectorToMatrix(pose_->forward(torch::cat({Normalise(b.next), t}, 1)))};
}

torch::Tensor Trainer::Losses(const Batch& b, StepReport& report) {
  const LossWeights& w = options_.loss;
  const int64_t h = options_.height, wd = options_.width;
  const auto disp = depth_->forward(Normalise(b.target));
  const auto [T_prev, T_next] = SourcePoses(b);
  const torch::Tensor id_prev = PhotometricError(b.prev, b.target);
  const torch::Tensor id_next = PhotometricError(b.next, b.target);
  torch::Tensor photo = torch::zeros({}), smooth = torch::zeros({}), depth0;
  for (int s = 0; s < kNumScales; ++s) {
    const torch::Tensor depth =
        SigmoidToDepth(s == 0 ? disp[0] : Resize(disp[static_cast<size_t>(s)], h, wd),
                       options_.min_depth, options_.max_depth);
    if (s == 0) depth0 = depth;
    if (w.photometric > 0) {
      const Warp wp = WarpToTarget(b.prev, depth, b.K, T_prev);
      const Warp wn = WarpToTarget(b.next, depth, b.K, T_next);
      photo = photo + MinReprojectionLoss({PhotometricError(wp.image, b.target),
                                           PhotometricError(wn.image, b.target)},
                                          {id_prev, id_next}, w.automask);
    }
    const torch::Tensor& d = disp[static_cast<size_t>(s)];
    smooth = smooth + SmoothnessLoss(d, Resize(b.target, d.size(2), d.size(3))) / std::pow(2.0, s);
  }
  torch::Tensor total = torch::zeros({});
  auto add = [&](const std::string& name, double weight, const torch::Tensor& value) {
    report.terms[name] = value.item<double>();
    total = total + weight * value;
  };
  if (w.photometric > 0) add("photo", w.photometric, photo / kNumScales);
  if (w.smoothness > 0) add("smooth", w.smoothness, smooth / kNumScales);
  if (w.consistency > 0) {
    torch::Tensor c = torch::zeros({});
    for (const auto& [src, T] : {std::pair{b.prev, T_prev}, std::pair{b.next, T_next}}) {
      const Warp wsrc = WarpToTarget(src, depth0, b.K, T);
      const torch::Tensor src_depth = SigmoidToDepth(depth_->forward(Normalise(src))[0],
                                                     options_.min_depth, options_.max_depth);
      c = c + DepthConsistencyLoss(wsrc.depth, Sample(src_depth, wsrc.grid), wsrc.valid) / 2;
    }
    add("consist", w.consistency, c);
  }
  if (w.supervised > 0) add("superv", w.supervised, SupervisedDepthLoss(depth0, b.depth));
  if (w.scale_bias > 0) {
    add("sbias", w.scale_bias, ScaleBiasLoss(depth0, b.depth, w.scale_bias_range));
  }
  if (w.feature_metric > 0) total = total + FeatureLosses(b, depth0, T_prev, T_next, report);
  return total;
}

// The auto-encoder learns features (reconstruction, discriminative and convergent terms); the
// feature-metric loss on its detached features trains depth and pose.
torch::Tensor Trainer::FeatureLosses(const Batch& b, const torch::Tensor& depth,
                                     const torch::Tensor& T_prev, const torch::Tensor& T_next,
                                     StepReport& report) {
  const LossWeights& w = options_.loss;
  const torch::Tensor f_tgt = features_->Encode(Normalise(b.target));
  const torch::Tensor half = Resize(b.target, f_tgt.size(2), f_tgt.size(3));
  const torch::Tensor recon = PhotometricError(features_->Decode(f_tgt), b.target).mean();
  const torch::Tensor dis = DiscriminativeTerm(f_tgt, half), cvt = ConvergentTerm(f_tgt, half);
  const torch::Tensor d_half = Resize(depth, f_tgt.size(2), f_tgt.size(3));
  const torch::Tensor K_half = ScaleK(b.K, 0.5);
  std::vector<torch::Tensor> warped;
  for (const auto& [src, T] : {std::pair{b.prev, T_prev}, std::pair{b.next, T_next}}) {
    const torch::Tensor f_src = features_->Encode(Normalise(src)).detach();
    warped.push_back(WarpToTarget(f_src, d_half, K_half, T).image);
  }
  const torch::Tensor fm = FeatureMetricLoss(f_tgt.detach(), warped);
  report.terms["fm"] = fm.item<double>();
  report.terms["ae"] = recon.item<double>();
  report.terms["fm_dis"] = dis.item<double>();
  report.terms["fm_cvt"] = cvt.item<double>();
  return w.feature_metric * fm + recon - w.feature_dis * dis + w.feature_cvt * cvt;
}

StepReport Trainer::Step() {
  StepReport report;
  report.total_steps = TotalSteps();
  report.epoch = static_cast<int>(step_ / StepsPerEpoch());
  // Every random draw of this step (auto-mask tie noise) depends on the seed and the step only.
  torch::manual_seed(options_.seed * 7919ULL + static_cast<uint64_t>(step_));
  const Batch b = MakeBatch(BatchIndices(step_));
  depth_->train();
  optimizer_->zero_grad();
  const torch::Tensor loss = Losses(b, report);
  loss.backward();
  optimizer_->step();
  report.total = loss.item<double>();
  report.step = ++step_;
  return report;
}

torch::Tensor Trainer::PredictDepth(const torch::Tensor& rgb) {
  torch::NoGradGuard no_grad;
  depth_->eval();
  return SigmoidToDepth(depth_->forward(Normalise(rgb))[0], options_.min_depth, options_.max_depth);
}

void Trainer::SaveCheckpoint(const fs::path& file) const {
  torch::serialize::OutputArchive archive;
  torch::serialize::OutputArchive net, optim;
  depth_->save(net);
  archive.write("depth", net);
  if (pose_) {
    torch::serialize::OutputArchive pose;
    pose_->save(pose);
    archive.write("pose", pose);
  }
  if (features_) {
    torch::serialize::OutputArchive feat;
    features_->save(feat);
    archive.write("features", feat);
  }
  optimizer_->save(optim);
  archive.write("optimizer", optim);
  archive.write("step", torch::tensor(step_));
  archive.write("size", torch::tensor({options_.height, options_.width}));
  const fs::path tmp = file.string() + ".tmp";
  archive.save_to(tmp.string());
  fs::rename(tmp, file);
}

void Trainer::LoadCheckpoint(const fs::path& file) {
  if (!fs::is_regular_file(file)) throw io::IoError(file, "checkpoint does not exist");
  try {
    torch::serialize::InputArchive archive, net, optim;
    archive.load_from(file.string());
    torch::Tensor size, step;
    archive.read("size", size);
    if (size[0].item<int64_t>() != options_.height || size[1].item<int64_t>() != options_.width) {
      throw io::IoError(file, "checkpoint is for " + std::to_string(size[0].item<int64_t>()) + "x" +
                                  std::to_string(size[1].item<int64_t>()) + ", not --size " +
                                  std::to_string(options_.height) + "x" +
                                  std::to_string(options_.width));
    }
    archive.read("depth", net);
    depth_->load(net);
    if (pose_) {
      torch::serialize::InputArchive pose;
      archive.read("pose", pose);
      pose_->load(pose);
    }
    if (features_) {
      torch::serialize::InputArchive feat;
      archive.read("features", feat);
      features_->load(feat);
    }
    archive.read("optimizer", optim);
    optimizer_->load(optim);
    archive.read("step", step);
    step_ = step.item<int64_t>();
  } catch (const c10::Error& e) {
    // First line only: torch appends a C++ stack trace.
    std::string what = e.what();
    what = what.substr(0, what.find('\n'));
    throw io::IoError(file,
                      "not a readable train-depth checkpoint (corrupt, or trained with other "
                      "pose/loss switches): " +
                          what);
  }
}

void AppendLossLog(const fs::path& file, const StepReport& report) {
  const bool fresh = !fs::exists(file) || fs::file_size(file) == 0;
  std::ofstream out(file, std::ios::app);
  if (fresh) {
    out << "step,epoch,total";
    for (const auto& [name, value] : report.terms) out << "," << name;
    out << "\n";
  }
  out << report.step << "," << report.epoch << "," << report.total;
  for (const auto& [name, value] : report.terms) out << "," << value;
  out << "\n";
  if (!out) throw io::IoError(file, "cannot write the loss log");
}

void TruncateLossLog(const fs::path& file, int64_t last_step) {
  std::ifstream in(file);
  if (!in) return;
  std::string line, kept;
  bool header = true;
  while (std::getline(in, line)) {
    if (header || std::stoll(line.substr(0, line.find(','))) <= last_step) kept += line + "\n";
    header = false;
  }
  in.close();
  std::ofstream(file, std::ios::trunc) << kept;
}

void PlotLossCurve(const fs::path& log, const fs::path& png) {
  std::ifstream in(log);
  std::string line;
  std::vector<double> loss;
  std::getline(in, line);  // header
  while (std::getline(in, line)) {
    std::stringstream ss(line);
    std::string step, epoch, total;
    std::getline(ss, step, ',');
    std::getline(ss, epoch, ',');
    std::getline(ss, total, ',');
    loss.push_back(std::stod(total));
  }
  constexpr int kW = 800, kH = 400, kPad = 40;
  cv::Mat img(kH, kW, CV_8UC3, cv::Scalar(255, 255, 255));
  cv::rectangle(img, {kPad, kPad}, {kW - kPad, kH - kPad}, cv::Scalar(0, 0, 0));
  if (loss.size() >= 2) {
    const auto [lo_it, hi_it] = std::minmax_element(loss.begin(), loss.end());
    const double lo = *lo_it, span = std::max(*hi_it - lo, 1e-12);
    auto point = [&](size_t i, double v) {
      return cv::Point(kPad + static_cast<int>((kW - 2 * kPad) * i / (loss.size() - 1)),
                       kH - kPad - static_cast<int>((kH - 2 * kPad) * (v - lo) / span));
    };
    double mean = loss[0];
    for (size_t i = 1; i < loss.size(); ++i) {
      cv::line(img, point(i - 1, loss[i - 1]), point(i, loss[i]), cv::Scalar(200, 160, 120));
      const double prev_mean = mean;
      mean = 0.95 * mean + 0.05 * loss[i];  // running mean shows the trend under batch noise
      cv::line(img, point(i - 1, prev_mean), point(i, mean), cv::Scalar(180, 0, 0), 2);
    }
    cv::putText(img,
                "total loss " + std::to_string(*hi_it) + " .. " + std::to_string(lo) + ", " +
                    std::to_string(loss.size()) + " steps",
                {kPad, kPad - 10}, cv::FONT_HERSHEY_SIMPLEX, 0.5, cv::Scalar(0, 0, 0));
  }
  if (!cv::imwrite(png.string(), img)) throw io::IoError(png, "cannot write the loss curve");
}

}  // namespace hsdslam::train
