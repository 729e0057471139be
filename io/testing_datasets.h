// Small synthetic TUM RGB-D and 7-Scenes folders for the io tests (header-only; not part of the
// library). The images are 640x480 like the real sensors; each is encoded once and copied.
#pragma once

#include <cmath>
#include <filesystem>
#include <fstream>
#include <string>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

namespace hsdslam::io::testing {

inline void WriteText(const std::filesystem::path& file, const std::string& text) {
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  out << text;
}

inline std::string ReadText(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

inline cv::Mat TestColorImage() {
  cv::Mat img(480, 640, CV_8UC3);
  for (int r = 0; r < img.rows; ++r) {
    for (int c = 0; c < img.cols; ++c) {
      img.at<cv::Vec3b>(r, c) = cv::Vec3b(static_cast<uint8_t>(c / 3), static_cast<uint8_t>(r / 2),
                                          static_cast<uint8_t>((r + c) % 256));
    }
  }
  return img;
}

// Raw 16-bit depth: `raw` everywhere except the top-left pixel, which holds `corner`.
inline cv::Mat TestDepthRaw(uint16_t raw, uint16_t corner) {
  cv::Mat d(480, 640, CV_16UC1, cv::Scalar(raw));
  d.at<uint16_t>(0, 0) = corner;
  return d;
}

inline std::string Stamp(double t) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.6f", t);
  return buf;
}

// Colour at 1000 + i/30 s, depth 5 ms later (raw 10000 = 2 m), ground truth at 100 Hz moving
// along x at 1 m/s from 999.9 s to the last frame + 0.1 s.
inline void WriteTumDataset(const std::filesystem::path& dir, int frames) {
  namespace fs = std::filesystem;
  fs::create_directories(dir / "rgb");
  fs::create_directories(dir / "depth");
  const fs::path rgb0 = dir / "rgb" / "template.png";
  const fs::path depth0 = dir / "depth" / "template.png";
  cv::imwrite(rgb0.string(), TestColorImage());
  cv::imwrite(depth0.string(), TestDepthRaw(10000, 0));
  std::string rgb_txt = "# color images\n# timestamp filename\n";
  std::string depth_txt = "# depth maps\n# timestamp filename\n";
  for (int i = 0; i < frames; ++i) {
    const std::string tc = Stamp(1000.0 + i / 30.0);
    const std::string td = Stamp(1000.0 + i / 30.0 + 0.005);
    fs::copy_file(rgb0, dir / "rgb" / (tc + ".png"));
    fs::copy_file(depth0, dir / "depth" / (td + ".png"));
    rgb_txt += tc + " rgb/" + tc + ".png\n";
    depth_txt += td + " depth/" + td + ".png\n";
  }
  fs::remove(rgb0);
  fs::remove(depth0);
  std::string gt = "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n";
  const int samples = static_cast<int>(std::ceil((frames / 30.0 + 0.2) * 100.0));
  for (int k = 0; k <= samples; ++k) {
    const double t = 999.9 + k * 0.01;
    gt += Stamp(t) + " " + Stamp(t - 1000.0) + " 0.5 1.0 0 0 0 1\n";
  }
  WriteText(dir / "rgb.txt", rgb_txt);
  WriteText(dir / "depth.txt", depth_txt);
  WriteText(dir / "groundtruth.txt", gt);
}

inline std::string SevenScenesStem(int i) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "frame-%06d", i);
  return buf;
}

// A 4x4 pose like KinectFusion's: a rotation about z by `angle` scaled by `scale` (slightly
// non-orthonormal for scale != 1), translation (i * 0.01, 0, 0).
inline std::string SevenScenesPose(int i, double angle, double scale) {
  const double c = std::cos(angle) * scale, s = std::sin(angle) * scale;
  char buf[512];
  std::snprintf(buf, sizeof(buf),
                "%.9e %.9e %.9e %.9e\n%.9e %.9e %.9e %.9e\n%.9e %.9e %.9e %.9e\n"
                "0.0 0.0 0.0 1.0\n",
                c, -s, 0.0, i * 0.01, s, c, 0.0, 0.0, 0.0, 0.0, scale, 0.0);
  return buf;
}

// Frames with colour jpg, depth png (raw 1500 = 1.5 m, corner pixel 65535) and poses.
inline void WriteSevenScenesDataset(const std::filesystem::path& dir, int frames,
                                    bool with_intrinsics = true) {
  namespace fs = std::filesystem;
  fs::create_directories(dir);
  const fs::path color0 = dir / "template.jpg";
  const fs::path depth0 = dir / "template.png";
  cv::imwrite(color0.string(), TestColorImage());
  cv::imwrite(depth0.string(), TestDepthRaw(1500, 65535));
  for (int i = 0; i < frames; ++i) {
    const std::string stem = SevenScenesStem(i);
    fs::copy_file(color0, dir / (stem + ".color.jpg"));
    fs::copy_file(depth0, dir / (stem + ".depth.png"));
    WriteText(dir / (stem + ".pose.txt"), SevenScenesPose(i, 0.01 * i, 0.9999));
  }
  fs::remove(color0);
  fs::remove(depth0);
  if (with_intrinsics) {
    WriteText(dir / "camera-intrinsics.txt",
              "5.85e+02 0.0 3.2e+02\n0.0 5.85e+02 2.4e+02\n0.0 0.0 1.0\n");
  }
}

}  // namespace hsdslam::io::testing
