#include "train/train_depth.h"

#include <chrono>

#include "io/error.h"
#include "train/onnx_export.h"
#include "train/trainer.h"

namespace hsdslam::train {
namespace fs = std::filesystem;
namespace {

TrainOptions ToTrainOptions(const TrainDepthJob& job) {
  TrainOptions o;
  o.height = job.height;
  o.width = job.width;
  o.epochs = job.epochs;
  o.max_steps = job.max_steps;
  o.batch = job.batch;
  o.learning_rate = job.learning_rate;
  o.seed = job.seed;
  o.threads = job.threads;
  o.pose = job.pose_network ? PoseSource::kNetwork : PoseSource::kKnown;
  o.min_depth = job.min_depth;
  o.max_depth = job.max_depth;
  o.loss.photometric = job.w_photometric;
  o.loss.smoothness = job.w_smoothness;
  o.loss.consistency = job.w_consistency;
  o.loss.feature_metric = job.w_feature_metric;
  o.loss.feature_dis = job.w_feature_dis;
  o.loss.feature_cvt = job.w_feature_cvt;
  o.loss.supervised = job.w_supervised;
  o.loss.scale_bias = job.w_scale_bias;
  o.loss.scale_bias_range = job.scale_bias_range;
  o.loss.automask = job.automask;
  return o;
}

void Export(Trainer& trainer, const TrainDepthJob& job, const fs::path& file) {
  ExportOptions e;
  e.height = job.height;
  e.width = job.width;
  e.min_depth = job.min_depth;
  e.max_depth = job.max_depth;
  e.mean = trainer.options().mean;
  e.stddev = trainer.options().stddev;
  // Known poses and depth supervision are metric; a pose network alone learns relative depth.
  e.metric = !job.pose_network || trainer.options().loss.NeedsReferenceDepth();
  e.description =
      "hsdslam train-depth, " + std::to_string(trainer.StepsDone()) + " steps: " + job.command_line;
  ExportDepthNetOnnx(trainer.depth_net(), e, file);
}

}  // namespace

TrainDepthResult RunTrainDepth(const TrainDepthJob& job,
                               const std::function<void(const std::string&)>& log,
                               const std::function<void(const TrainProgress&)>& progress) {
  const TrainOptions options = ToTrainOptions(job);
  options.Check();
  if (job.checkpoint_every < 1) throw std::invalid_argument("train-depth: checkpoint_every >= 1");
  if (job.resume && !job.init_model.empty()) {
    throw std::invalid_argument("train-depth: --init and --resume exclude each other");
  }
  TripletDataOptions data_options;
  data_options.sequences = job.data;
  data_options.height = job.height;
  data_options.width = job.width;
  data_options.gap = job.gap;
  data_options.max_frames = job.max_frames;
  data_options.need_poses = !job.pose_network;
  data_options.need_depth = options.loss.NeedsReferenceDepth();
  const TripletData data = LoadTriplets(data_options);
  log("train-depth: " + std::to_string(data.triplets.size()) + " triplets from " +
      std::to_string(data.sequences.size()) + " sequence(s)");
  fs::create_directories(job.out);
  TrainDepthResult result;
  result.checkpoint = job.out / "checkpoint.pt";
  result.onnx = job.out / "depth.onnx";
  result.loss_curve = job.out / "loss_curve.png";
  const fs::path loss_log = job.out / "loss.csv";
  Trainer trainer(options, data);
  if (job.resume) {
    trainer.LoadCheckpoint(result.checkpoint);
    TruncateLossLog(loss_log, trainer.StepsDone());
    log("train-depth: resumed at step " + std::to_string(trainer.StepsDone()));
  } else {
    fs::remove(loss_log);
    if (!job.init_model.empty()) {
      ImportDepthNetOnnx(trainer.depth_net(), job.init_model);
      log("train-depth: depth network initialised from " + job.init_model.string());
    }
  }
  const auto start = std::chrono::steady_clock::now();
  const int64_t first = trainer.StepsDone();
  while (trainer.StepsDone() < trainer.TotalSteps()) {
    const StepReport r = trainer.Step();
    AppendLossLog(loss_log, r);
    const double seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (progress) {
      progress({r.step, r.total_steps, r.epoch, r.total,
                seconds / static_cast<double>(r.step - first), r.terms});
    }
    if (r.step % job.checkpoint_every == 0 || r.step == r.total_steps) {
      trainer.SaveCheckpoint(result.checkpoint);
      PlotLossCurve(loss_log, result.loss_curve);
    }
  }
  result.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  result.steps = trainer.StepsDone();
  if (!fs::exists(result.checkpoint)) trainer.SaveCheckpoint(result.checkpoint);
  if (fs::exists(loss_log)) PlotLossCurve(loss_log, result.loss_curve);
  Export(trainer, job, result.onnx);
  return result;
}

}  // namespace hsdslam::train
