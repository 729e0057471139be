#include "depth/depth_source.h"

#include <fmt/format.h>
#include <spdlog/spdlog.h>

#include <cmath>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <stdexcept>
#include <utility>

#include "depth/npy.h"
#include "io/depth_image.h"
#include "io/error.h"
#include "io/lidar.h"

namespace hsdslam::depth {
namespace {

DepthMap Invalid(const geometry::PinholeCamera& cam) {
  DepthMap m;
  m.depth = cv::Mat::zeros(cam.height(), cam.width(), CV_32F);
  m.valid = false;
  return m;
}

// Maps from other tools may come at another resolution (a network's): they are resized, nearest
// keeping invalid pixels invalid. A map of another aspect ratio (beyond 2 %, which covers the
// rounding of a network's input size) is not a map of this image: the frame gets no depth.
DepthMap FitToCamera(cv::Mat depth, const geometry::PinholeCamera& cam) {
  DepthMap m;
  if (depth.cols == cam.width() && depth.rows == cam.height()) {
    m.depth = std::move(depth);
    return m;
  }
  const double aspect_ratio = depth.empty() ? 0.0
                                            : (static_cast<double>(depth.cols) * cam.height()) /
                                                  (static_cast<double>(depth.rows) * cam.width());
  if (std::abs(aspect_ratio - 1.0) > 0.02) {
    m = Invalid(cam);
    m.warnings.push_back(
        fmt::format("depth: a {}x{} map does not fit the {}x{} camera (frame "
                    "processed without depth)",
                    depth.cols, depth.rows, cam.width(), cam.height()));
    return m;
  }
  cv::resize(depth, m.depth, cv::Size(cam.width(), cam.height()), 0, 0, cv::INTER_NEAREST);
  return m;
}

class NetworkSource : public DepthSource {
 public:
  NetworkSource(const OnnxDepthOptions& o, double k) : net_(o), k_(k) {}
  std::string Name() const override { return "network"; }
  io::DepthNoiseModel Noise(const io::Sequence&) const override {
    return io::DepthNoiseModel::Relative(k_);
  }
  void CheckSequence(const io::Sequence& seq) const override {
    if (net_.options().output == OutputKind::kDisparity && !(seq.Camera().fx() > 0)) {
      throw std::invalid_argument("network: disparity output needs the camera's fx");
    }
  }
  DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& frame) override {
    const cv::Mat& img = frame.color.empty() ? frame.gray : frame.color;
    NetworkOutput out = net_.Infer(img, seq.Camera().fx());
    DepthMap m = FitToCamera(out.depth, seq.Camera());
    m.valid = m.valid && out.valid;
    return m;
  }

 private:
  OnnxDepthNetwork net_;
  double k_;
};

class StereoSource : public DepthSource {
 public:
  StereoSource(StereoOptions o, double sigma_d) : options_(std::move(o)), sigma_d_(sigma_d) {
    options_.Check();
  }
  std::string Name() const override { return "stereo"; }
  io::FrameRequest Needs() const override { return {true, false}; }
  io::DepthNoiseModel Noise(const io::Sequence& seq) const override {
    return io::DepthNoiseModel::Stereo(sigma_d_, seq.Camera().fx() * seq.Baseline());
  }
  void CheckSequence(const io::Sequence& seq) const override {
    if (!seq.Has(io::Channel::kRight) || !(seq.Baseline() > 0)) {
      throw std::invalid_argument("stereo depth needs a right camera, but " + seq.Root().string() +
                                  " (" + seq.Format() + ") has none");
    }
  }
  DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& frame) override {
    if (frame.right.empty()) return Invalid(seq.Camera());
    const cv::Mat& left = frame.color.empty() ? frame.gray : frame.color;
    StereoResult r =
        ComputeStereoDepth(left, frame.right, seq.Camera().fx(), seq.Baseline(), options_);
    DepthMap m;
    m.depth = r.depth;
    m.confidence = r.confidence;
    return m;
  }

 private:
  StereoOptions options_;
  double sigma_d_;
};

class SensorSource : public DepthSource {
 public:
  std::string Name() const override { return "sensor"; }
  io::FrameRequest Needs() const override { return {false, true}; }
  io::DepthNoiseModel Noise(const io::Sequence&) const override {
    return io::DepthNoiseModel::StructuredLight();
  }
  void CheckSequence(const io::Sequence& seq) const override {
    if (!seq.Has(io::Channel::kDepth)) {
      throw std::invalid_argument("sensor depth: " + seq.Root().string() + " (" + seq.Format() +
                                  ") has no depth channel");
    }
  }
  DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& frame) override {
    if (frame.depth.empty()) return Invalid(seq.Camera());
    return FitToCamera(frame.depth, seq.Camera());
  }
};

class LidarSource : public DepthSource {
 public:
  std::string Name() const override { return "lidar"; }
  // Range noise of a few centimetres plus the projection's edge errors.
  io::DepthNoiseModel Noise(const io::Sequence&) const override {
    return io::DepthNoiseModel::Constant(0.02);
  }
  void CheckSequence(const io::Sequence& seq) const override {
    if (!seq.Has(io::Channel::kLidar) || !seq.T_cam_lidar()) {
      throw std::invalid_argument("lidar depth: " + seq.Root().string() + " (" + seq.Format() +
                                  ") has no LiDAR scans with extrinsics");
    }
  }
  DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& frame) override {
    const auto scan = seq.LoadLidar(frame.index);
    const auto T = seq.T_cam_lidar();
    if (!scan || !T) return Invalid(seq.Camera());
    DepthMap m;
    m.depth = io::ProjectLidarToDepth(*scan, *T, seq.Camera());
    return m;
  }
};

class GroundTruthSource : public DepthSource {
 public:
  std::string Name() const override { return "gt"; }
  // Exact up to float rounding: the surfel discs' own approximation of the surface remains.
  io::DepthNoiseModel Noise(const io::Sequence&) const override {
    return io::DepthNoiseModel::Exact();
  }
  void CheckSequence(const io::Sequence& seq) const override {
    if (!seq.Has(io::Channel::kGroundTruthDepth)) {
      throw std::invalid_argument("gt depth: " + seq.Root().string() + " (" + seq.Format() +
                                  ") has no ground-truth depth");
    }
  }
  DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& frame) override {
    auto gt = seq.LoadGroundTruthDepth(frame.index);
    if (!gt || gt->empty()) return Invalid(seq.Camera());
    return FitToCamera(*gt, seq.Camera());
  }
};

// A folder of per-frame maps named like the frames' images.
class FolderSource : public DepthSource {
 public:
  FolderSource(std::string name, std::filesystem::path dir, double png_scale, double k)
      : name_(std::move(name)), dir_(std::move(dir)), png_scale_(png_scale), k_(k) {}
  std::string Name() const override { return name_; }
  io::DepthNoiseModel Noise(const io::Sequence&) const override {
    return io::DepthNoiseModel::Relative(k_);
  }
  void CheckSequence(const io::Sequence& seq) const override {
    const auto dir = Folder(seq);
    if (!std::filesystem::is_directory(dir)) {
      throw io::IoError(dir, name_ == "predicted"
                                 ? "no predicted_depth/ folder beside the sequence's images"
                                 : "depth folder does not exist");
    }
  }
  DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& frame) override {
    const auto dir = Folder(seq);
    const std::string stem = frame.name.empty() ? seq.FrameName(frame.index) : frame.name;
    const auto file = FindDepthFile(dir, stem);
    if (!file) {
      spdlog::warn("{}: no depth map for frame {} in {}", name_, stem, dir.string());
      return Invalid(seq.Camera());
    }
    return FitToCamera(ReadDepthFile(*file, png_scale_), seq.Camera());
  }

 private:
  std::filesystem::path Folder(const io::Sequence& seq) const {
    if (!dir_.empty()) return dir_;
    // A rendered KITTI-layout sequence keeps predicted_depth/ in its root next to image_2/.
    return seq.Root() / "predicted_depth";
  }
  std::string name_;
  std::filesystem::path dir_;
  double png_scale_;
  double k_;
};

// Applies scale recovery to an up-to-scale source, with an optional metric reference source.
class ScaledSource : public DepthSource {
 public:
  ScaledSource(std::unique_ptr<DepthSource> inner, std::unique_ptr<DepthSource> reference,
               ScaleRecoveryOptions options)
      : inner_(std::move(inner)), reference_(std::move(reference)), options_(std::move(options)) {}
  std::string Name() const override {
    std::string name = inner_->Name() + "+scale-" + ScaleMethodName(options_.method);
    if (reference_) name.append("(").append(reference_->Name()).append(")");
    return name;
  }
  io::FrameRequest Needs() const override {
    return reference_ ? inner_->Needs() | reference_->Needs() : inner_->Needs();
  }
  io::DepthNoiseModel Noise(const io::Sequence& seq) const override { return inner_->Noise(seq); }
  void CheckSequence(const io::Sequence& seq) const override {
    inner_->CheckSequence(seq);
    if (reference_) reference_->CheckSequence(seq);
    Resolved(seq).Check();
  }
  DepthMap ComputeFrame(const io::Sequence& seq, const io::Frame& frame) override {
    if (!recovery_) recovery_.emplace(Resolved(seq));
    DepthMap m = inner_->ComputeFrame(seq, frame);
    cv::Mat ref;
    if (reference_) {
      DepthMap r = reference_->ComputeFrame(seq, frame);
      if (r.valid) ref = r.depth;
      for (std::string& w : r.warnings) m.warnings.push_back("reference " + std::move(w));
    }
    if (!m.valid) {
      // Keep the history untouched: an invalid frame has no depth to scale.
      FrameScale fs;
      fs.method = ScaleMethodName(options_.method);
      m.scale = fs;
      return m;
    }
    m.scale = recovery_->Next(m.depth, ref, seq.Camera());
    if (!m.scale->known) {
      // Unscaled network depth must not pass for metric depth.
      m.depth.setTo(0.0f);
      m.valid = false;
    }
    return m;
  }

 private:
  ScaleRecoveryOptions Resolved(const io::Sequence& seq) const {
    ScaleRecoveryOptions o = options_;
    if (o.camera_height <= 0 && seq.CameraHeight()) o.camera_height = *seq.CameraHeight();
    return o;
  }
  std::unique_ptr<DepthSource> inner_;
  std::unique_ptr<DepthSource> reference_;
  ScaleRecoveryOptions options_;
  std::optional<ScaleRecovery> recovery_;
};

std::unique_ptr<DepthSource> MakeBase(const DepthSourceOptions& o) {
  if (o.source == "network") return std::make_unique<NetworkSource>(o.network, o.relative_sigma);
  if (o.source == "stereo") {
    return std::make_unique<StereoSource>(o.stereo, o.stereo_disparity_sigma_px);
  }
  if (o.source == "sensor") return std::make_unique<SensorSource>();
  if (o.source == "lidar") return std::make_unique<LidarSource>();
  if (o.source == "gt") return std::make_unique<GroundTruthSource>();
  if (o.source == "predicted") {
    return std::make_unique<FolderSource>("predicted", o.depth_dir, o.png_scale, o.relative_sigma);
  }
  if (o.source == "file") {
    return std::make_unique<FolderSource>("file", o.depth_dir, o.png_scale, o.relative_sigma);
  }
  throw std::invalid_argument("unknown depth source '" + o.source + "'");
}

}  // namespace

const std::vector<std::string>& DepthSourceNames() {
  static const std::vector<std::string> kNames = {"network", "stereo",    "sensor", "lidar",
                                                  "gt",      "predicted", "file"};
  return kNames;
}

void DepthSourceOptions::Check() const {
  bool known = false;
  for (const auto& n : DepthSourceNames()) known = known || n == source;
  if (!known) {
    std::string list;
    for (const auto& n : DepthSourceNames()) list += (list.empty() ? "" : ", ") + n;
    throw std::invalid_argument("unknown depth source '" + source + "' (one of: " + list + ")");
  }
  if (source == "network") network.Check();
  if (source == "stereo") stereo.Check();
  if (source == "file" && depth_dir.empty()) {
    throw std::invalid_argument("depth source 'file' needs a folder (--depth-dir)");
  }
  if (!(png_scale > 0)) throw std::invalid_argument("png scale must be > 0");
  if (!(relative_sigma > 0 && relative_sigma < 1)) {
    throw std::invalid_argument("relative depth sigma must be in (0, 1)");
  }
  if (!(stereo_disparity_sigma_px > 0)) {
    throw std::invalid_argument("stereo disparity sigma must be > 0");
  }
  if (!scale_reference.empty() && scale_reference != "lidar" && scale_reference != "stereo") {
    throw std::invalid_argument("scale reference must be lidar or stereo, got '" + scale_reference +
                                "'");
  }
  if (scale.window < 1) throw std::invalid_argument("scale: window must be >= 1");
  scale.ground.Check();
}

std::unique_ptr<DepthSource> MakeDepthSource(const DepthSourceOptions& options) {
  options.Check();
  auto base = MakeBase(options);
  if (options.scale.method == ScaleMethod::kNone) return base;
  std::unique_ptr<DepthSource> reference;
  if (options.scale.method == ScaleMethod::kLidar) {
    reference = std::make_unique<LidarSource>();
  } else if (options.scale.method == ScaleMethod::kSparse) {
    if (options.scale_reference == "stereo") {
      reference = std::make_unique<StereoSource>(options.stereo, options.stereo_disparity_sigma_px);
    } else {
      // Empty reference name resolves to LiDAR here; the CLI picks stereo for scan-less data.
      reference = std::make_unique<LidarSource>();
    }
  }
  return std::make_unique<ScaledSource>(std::move(base), std::move(reference), options.scale);
}

cv::Mat ReadDepthFile(const std::filesystem::path& file, double png_scale) {
  if (!std::filesystem::is_regular_file(file)) throw io::IoError(file, "depth file does not exist");
  const std::string ext = file.extension().string();
  cv::Mat d;
  if (ext == ".npy") {
    d = ReadNpy(file);
  } else if (ext == ".png") {
    d = io::ReadDepthPng(file, png_scale);
  } else {
    const cv::Mat raw = cv::imread(file.string(), cv::IMREAD_UNCHANGED);
    if (raw.empty()) {
      throw io::IoError(file,
                        "depth map does not decode (for EXR, OpenCV needs "
                        "OPENCV_IO_ENABLE_OPENEXR=1)");
    }
    if (raw.channels() != 1 || (raw.depth() != CV_32F && raw.depth() != CV_64F)) {
      throw io::IoError(file, "depth map must be single-channel float (metres)");
    }
    raw.convertTo(d, CV_32F);
  }
  // Non-finite and negative values mean "no data".
  for (int r = 0; r < d.rows; ++r) {
    float* p = d.ptr<float>(r);
    for (int c = 0; c < d.cols; ++c) {
      if (!std::isfinite(p[c]) || p[c] < 0) p[c] = 0.0f;
    }
  }
  return d;
}

std::optional<std::filesystem::path> FindDepthFile(const std::filesystem::path& dir,
                                                   const std::string& name) {
  for (const char* ext : {".png", ".npy", ".pfm", ".exr", ".tiff", ".tif"}) {
    auto f = dir / (name + ext);
    if (std::filesystem::is_regular_file(f)) return f;
  }
  return std::nullopt;
}

}  // namespace hsdslam::depth
