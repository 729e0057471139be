// hsdslam train-depth: trains the depth network on KITTI-layout sequences with libtorch and
// exports it to ONNX for --depth network. Without libtorch in the build it says so and fails.
#include <unistd.h>

#include <cstdio>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "apps/hsdslam/commands.h"

#if HSDSLAM_HAVE_TORCH
#include "train/train_depth.h"
#endif

namespace hsdslam::app {
namespace {

#if HSDSLAM_HAVE_TORCH
struct TrainDepthArgs {
  train::TrainDepthJob job;
  std::vector<std::string> data;
  std::vector<int> size = {96, 320};
  std::string pose = "known";
};

// One line per step on a terminal (redrawn in place), every 10 steps otherwise.
void PrintProgress(const train::TrainProgress& p) {
  const bool tty = isatty(fileno(stderr)) != 0;
  if (!tty && p.step % 10 != 0 && p.step != p.total_steps) return;
  std::string terms;
  for (const auto& [name, value] : p.terms)
    terms += " " + name + " " + std::to_string(value).substr(0, 7);
  constexpr int kWidth = 24;
  const int filled = static_cast<int>(kWidth * p.step / std::max<int64_t>(p.total_steps, 1));
  const double eta = p.seconds_per_step * static_cast<double>(p.total_steps - p.step);
  std::fprintf(stderr, "%strain [%s%s] %lld/%lld ep %d loss %.4f |%s | %.2f s/step, %.0f s left%s",
               tty ? "\r" : "", std::string(filled, '#').c_str(),
               std::string(kWidth - filled, '.').c_str(), static_cast<long long>(p.step),
               static_cast<long long>(p.total_steps), p.epoch, p.total, terms.c_str(),
               p.seconds_per_step, eta, tty && p.step < p.total_steps ? "" : "\n");
  std::fflush(stderr);
}

int RunTrainDepth(TrainDepthArgs& args) {
  if (args.size.size() != 2) throw std::invalid_argument("--size takes HxW");
  args.job.height = args.size[0];
  args.job.width = args.size[1];
  args.job.pose_network = args.pose == "network";
  // The model's doc string records how it was trained.
  std::string& cmd = args.job.command_line;
  cmd = "hsdslam train-depth --data";
  for (const auto& d : args.data) {
    args.job.data.emplace_back(d);
    cmd += " " + d;
  }
  cmd += " --size " + std::to_string(args.job.height) + "x" + std::to_string(args.job.width) +
         " --epochs " + std::to_string(args.job.epochs) + " --batch " +
         std::to_string(args.job.batch) + " --seed " + std::to_string(args.job.seed) + " --pose " +
         args.pose;
  if (!args.job.init_model.empty()) cmd += " --init " + args.job.init_model.string();
  const train::TrainDepthResult r = train::RunTrainDepth(
      args.job, [](const std::string& line) { std::cerr << line << "\n"; }, PrintProgress);
  std::cout << "steps:       " << r.steps << " (" << r.seconds << " s this run)\n"
            << "checkpoint:  " << r.checkpoint.string() << "\n"
            << "loss curve:  " << r.loss_curve.string() << "\n"
            << "onnx model:  " << r.onnx.string() << "  (hsdslam run --depth network --model "
            << r.onnx.string() << ")\n";
  return 0;
}

void AddOptions(CLI::App* sub, TrainDepthArgs& a) {
  train::TrainDepthJob& j = a.job;
  sub->add_option("--data", a.data, "KITTI-layout sequences (or any format hsdslam reads)")
      ->required()
      ->expected(1, -1);
  sub->add_option("--out", j.out,
                  "Output folder: checkpoint.pt, loss.csv, loss_curve.png, depth.onnx")
      ->required();
  sub->add_option("--size", a.size, "Network input HxW (multiples of 32)")
      ->delimiter('x')
      ->expected(2)
      ->capture_default_str();
  sub->add_option("--epochs", j.epochs, "Passes over the triplets")->capture_default_str();
  sub->add_option("--max-steps", j.max_steps, "Stop after this many steps in all (0: epochs)");
  sub->add_option("--batch", j.batch, "Triplets per step")->capture_default_str();
  sub->add_option("--lr", j.learning_rate, "Adam learning rate")->capture_default_str();
  sub->add_option("--seed", j.seed, "Seed of the weights, the batch order and the noise")
      ->capture_default_str();
  auto* resume = sub->add_flag("--resume", j.resume, "Continue from OUT/checkpoint.pt");
  sub->add_option("--init", j.init_model,
                  "Start from the weights of a model train-depth exported (ONNX), e.g. the "
                  "shipped one, with a fresh optimiser")
      ->check(CLI::ExistingFile)
      ->excludes(resume);
  sub->add_option("--pose", a.pose, "known (the sequences' poses: metric) or network")
      ->check(CLI::IsMember({"known", "network"}))
      ->capture_default_str();
  sub->add_option("--gap", j.gap, "Frames between a target and its neighbours")
      ->capture_default_str();
  sub->add_option("--max-frames", j.max_frames, "Frames per sequence (0: all)");
  sub->add_option("--threads", j.threads, "Torch threads (0: its default)");
  sub->add_option("--checkpoint-every", j.checkpoint_every, "Steps between checkpoints")
      ->capture_default_str();
  const std::string g = "Losses (weight 0 = off)";
  sub->add_option("--w-photo", j.w_photometric, "SSIM+L1 minimum reprojection")
      ->capture_default_str()
      ->group(g);
  sub->add_flag("!--no-automask", j.automask, "Switch off auto-masking of static pixels")->group(g);
  sub->add_option("--w-smooth", j.w_smoothness, "Edge-aware smoothness")
      ->capture_default_str()
      ->group(g);
  sub->add_option("--w-consistency", j.w_consistency, "Depth consistency with the neighbours")
      ->capture_default_str()
      ->group(g);
  sub->add_option("--w-fm", j.w_feature_metric, "Feature-metric loss")
      ->capture_default_str()
      ->group(g);
  sub->add_option("--w-fm-dis", j.w_feature_dis, "Its discriminative term")
      ->capture_default_str()
      ->group(g);
  sub->add_option("--w-fm-cvt", j.w_feature_cvt, "Its convergent term")
      ->capture_default_str()
      ->group(g);
  sub->add_option("--w-supervised", j.w_supervised,
                  "Log-L1 to the sequences' depth (exact or LiDAR)")
      ->capture_default_str()
      ->group(g);
  sub->add_option("--w-scale-bias", j.w_scale_bias,
                  "Per image |mean log ratio| to the sequences' depth within --scale-bias-range")
      ->capture_default_str()
      ->group(g);
  sub->add_option("--scale-bias-range", j.scale_bias_range,
                  "Depth, m, within which --w-scale-bias reads the reference")
      ->capture_default_str()
      ->check(CLI::PositiveNumber)
      ->group(g);
  sub->add_option("--min-depth", j.min_depth, "Smallest depth the network can output, m")
      ->capture_default_str();
  sub->add_option("--max-depth", j.max_depth, "Largest depth the network can output, m")
      ->capture_default_str();
}
#endif

}  // namespace

void AddTrainDepthCommand(CLI::App& app) {
  auto* sub =
      app.add_subcommand("train-depth", "Train the depth network (libtorch) and export it to ONNX");
#if HSDSLAM_HAVE_TORCH
  auto args = std::make_shared<TrainDepthArgs>();
  AddOptions(sub, *args);
  sub->footer(
      "Examples:\n"
      "  hsdslam train-depth --data town2/sequences/00 --out train2 --size 96x320 --epochs 5\n"
      "  hsdslam train-depth --data town2/sequences/00 --out train2 --epochs 10 --resume\n"
      "  hsdslam train-depth --data my_drive/sequences/00 --out tuned --init "
      "models/town-depth-96x320.onnx\n"
      "  hsdslam run --seq town3/sequences/00 --depth network --model train2/depth.onnx ...");
  sub->callback([args] { RunCommand([args] { return RunTrainDepth(*args); }); });
#else
  sub->allow_extras();
  sub->callback([] {
    RunCommand([] {
      std::cerr << "error: this hsdslam was built without libtorch, so train-depth is not "
                   "available; install libtorch-dev and libonnx-dev (scripts/setup.sh) and "
                   "rebuild with -DHSDSLAM_WITH_TORCH=ON\n";
      return 2;
    });
  });
#endif
}

}  // namespace hsdslam::app
