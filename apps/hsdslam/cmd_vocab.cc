// hsdslam vocab: trains our own ORB bag-of-words vocabulary from image folders (no downloaded
// vocabulary is needed) and describes an existing one.
#include <fmt/format.h>
#include <spdlog/spdlog.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <opencv2/imgcodecs.hpp>
#include <string>
#include <vector>

#include "apps/hsdslam/commands.h"
#include "apps/hsdslam/progress.h"
#include "io/error.h"
#include "sparse/orb_extractor.h"
#include "sparse/vocabulary.h"

namespace hsdslam::app {

namespace {

namespace fs = std::filesystem;

struct VocabTrainArgs {
  std::vector<std::string> images;
  std::string out;
  int max_images = 0;
  int features = 1000;
  int branching = 10;
  int depth = 5;
  uint64_t seed = 1;
  int iterations = 10;
  bool no_recursive = false;
};

bool IsImageFile(const fs::path& p) {
  std::string ext = p.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext == ".png" || ext == ".jpg" || ext == ".jpeg";
}

// PNG keeps its bit depth at byte 24 (in the IHDR chunk): 16-bit depth maps that share folders
// with the colour images (7-Scenes, TUM) are left out before sampling, without decoding them.
bool IsSixteenBitPng(const fs::path& p) {
  std::string ext = p.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  if (ext != ".png") return false;
  std::ifstream in(p, std::ios::binary);
  char header[26] = {};
  if (!in.read(header, sizeof(header))) return false;  // decoding will report it
  static constexpr unsigned char kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (std::memcmp(header, kSignature, 8) != 0) return false;
  return static_cast<unsigned char>(header[24]) > 8;
}

std::vector<fs::path> CollectImages(const std::vector<std::string>& dirs, bool recursive,
                                    size_t* sixteen_bit) {
  std::vector<fs::path> all;
  for (const std::string& d : dirs) {
    const fs::path dir(d);
    if (!fs::is_directory(dir)) throw io::IoError(dir, "not a folder");
    std::vector<fs::path> found;
    auto consider = [&](const fs::directory_entry& e) {
      if (!e.is_regular_file() || !IsImageFile(e.path())) return;
      if (IsSixteenBitPng(e.path())) {
        ++*sixteen_bit;
      } else {
        found.push_back(e.path());
      }
    };
    if (recursive) {
      for (const auto& e : fs::recursive_directory_iterator(dir)) consider(e);
    } else {
      for (const auto& e : fs::directory_iterator(dir)) consider(e);
    }
    std::sort(found.begin(), found.end());  // directory order is not deterministic
    all.insert(all.end(), found.begin(), found.end());
  }
  return all;
}

int RunVocabTrain(const VocabTrainArgs& args) {
  sparse::OrbExtractorOptions eo;
  eo.num_features = args.features;
  eo.Check();
  sparse::VocabularyOptions vo;
  vo.branching = args.branching;
  vo.depth = args.depth;
  vo.seed = args.seed;
  vo.kmeans_iterations = args.iterations;
  vo.Check();
  if (args.max_images < 0) throw std::invalid_argument("--max-images must be >= 0");

  size_t sixteen_bit = 0;
  std::vector<fs::path> files = CollectImages(args.images, !args.no_recursive, &sixteen_bit);
  if (sixteen_bit > 0) {
    spdlog::info("left out {} 16-bit PNGs (depth maps, not intensity images)", sixteen_bit);
  }
  if (files.empty()) {
    throw std::runtime_error("no 8-bit .png/.jpg images found in the given folders");
  }
  if (args.max_images > 0 && static_cast<size_t>(args.max_images) < files.size()) {
    // An even spread over all the images rather than the first N (consecutive frames repeat).
    std::vector<fs::path> picked;
    for (size_t i = 0; i < static_cast<size_t>(args.max_images); ++i) {
      picked.push_back(files[i * files.size() / args.max_images]);
    }
    files = std::move(picked);
  }
  spdlog::info("vocab train: {} images, {} features each, k={} L={} seed={}", files.size(),
               args.features, args.branching, args.depth, args.seed);

  const sparse::OrbExtractor extractor(eo);
  std::vector<cv::Mat> descriptors(files.size());
  std::vector<char> skipped(files.size(), 0);
  ProgressBar bar("extracting ORB", files.size());
  constexpr size_t kBatch = 16;  // progress is reported between parallel batches
  for (size_t start = 0; start < files.size(); start += kBatch) {
    const size_t end = std::min(files.size(), start + kBatch);
    tbb::parallel_for(start, end, [&](size_t i) {
      // Unchanged, so that 16-bit depth maps in the same folders are recognised and skipped.
      const cv::Mat img = cv::imread(files[i].string(), cv::IMREAD_UNCHANGED);
      if (img.empty() || img.depth() != CV_8U ||
          (img.channels() != 1 && img.channels() != 3 && img.channels() != 4)) {
        skipped[i] = 1;
        return;
      }
      std::vector<cv::KeyPoint> kps;
      extractor.Extract(img, &kps, &descriptors[i]);
    });
    bar.Update(end);
  }
  bar.Finish();
  size_t num_skipped = 0;
  size_t num_descriptors = 0;
  for (size_t i = 0; i < files.size(); ++i) {
    if (skipped[i]) {
      ++num_skipped;
      spdlog::debug("skipped {} (unreadable or not an 8-bit image)", files[i].string());
    }
    num_descriptors += static_cast<size_t>(descriptors[i].rows);
  }
  if (num_skipped > 0) {
    spdlog::info("skipped {} files that are not 8-bit images (e.g. 16-bit depth maps)",
                 num_skipped);
  }
  if (num_descriptors == 0) throw std::runtime_error("no ORB features found in the images");

  spdlog::info("training on {} descriptors from {} images", num_descriptors,
               files.size() - num_skipped);
  const auto t0 = std::chrono::steady_clock::now();
  const sparse::Vocabulary voc = sparse::Vocabulary::Train(descriptors, vo);
  const double seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();

  const fs::path out(args.out);
  if (out.has_parent_path()) fs::create_directories(out.parent_path());
  voc.Save(out);
  std::cout << fmt::format("vocabulary: {} words ({} nodes), k={} L={}, trained in {:.1f} s\n",
                           voc.NumWords(), voc.NumNodes(), voc.Branching(), voc.Depth(), seconds)
            << fmt::format("images: {} used, {} skipped; descriptors: {}\n",
                           files.size() - num_skipped, num_skipped, num_descriptors)
            << "wrote " << out.string() << " (" << fs::file_size(out) << " bytes)\n";
  return 0;
}

int RunVocabInfo(const std::string& file) {
  const sparse::Vocabulary voc = sparse::Vocabulary::Load(file);
  std::cout << fmt::format("{}: {} words, {} nodes, branching {}, depth {}\n", file, voc.NumWords(),
                           voc.NumNodes(), voc.Branching(), voc.Depth());
  return 0;
}

}  // namespace

void AddVocabCommand(CLI::App& app) {
  auto* vocab = app.add_subcommand("vocab", "Bag-of-words vocabulary for ORB features");
  vocab->require_subcommand(1);
  vocab->footer(
      "Example:\n  hsdslam vocab train --images ../shared/data/7scenes --out orb.voc "
      "--max-images 100");

  auto args = std::make_shared<VocabTrainArgs>();
  auto* train = vocab->add_subcommand(
      "train",
      "Extract ORB features from image folders and train a vocabulary (hierarchical "
      "k-majority tree with tf-idf weights) in hsdslam's own binary format");
  train
      ->add_option("--images", args->images, "Folders with .png/.jpg images (searched recursively)")
      ->required()
      ->expected(1, -1);
  train->add_option("--out", args->out, "Output vocabulary file (e.g. orb.voc)")->required();
  train
      ->add_option("--max-images", args->max_images,
                   "Use at most N images, spread evenly over all found (0 = all)")
      ->capture_default_str();
  train->add_option("--features", args->features, "ORB features per image")->capture_default_str();
  train->add_option("--branching", args->branching, "Children per tree node (k)")
      ->capture_default_str();
  train->add_option("--depth", args->depth, "Tree levels (L); up to k^L words")
      ->capture_default_str();
  train->add_option("--seed", args->seed, "Seed of the cluster initialisation")
      ->capture_default_str();
  train->add_option("--iterations", args->iterations, "k-majority iterations per node (at most)")
      ->capture_default_str();
  train->add_flag("--no-recursive", args->no_recursive, "Only the images directly in each folder");
  train->footer(
      "Example:\n  hsdslam vocab train --images ../shared/data/7scenes "
      "../shared/data/kitti-odometry/sequences/00/image_0 --out orb.voc --max-images 400 "
      "--features 1000 --branching 10 --depth 5");
  train->callback([args] { RunCommand([args] { return RunVocabTrain(*args); }); });

  auto file = std::make_shared<std::string>();
  auto* info = vocab->add_subcommand("info", "Print the size of a vocabulary file");
  info->add_option("FILE", *file, "Vocabulary file written by 'hsdslam vocab train'")->required();
  info->footer("Example:\n  hsdslam vocab info orb.voc");
  info->callback([file] { RunCommand([file] { return RunVocabInfo(*file); }); });
}

}  // namespace hsdslam::app
