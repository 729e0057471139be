// Export of a trained DepthNet to ONNX for cv::dnn (depth/onnx_depth_network.h): the graph is
// written node by node with libonnx's protobuf classes (onnx::ModelProto) from the weights, so no
// tracer is needed; only the full-resolution output is kept, as inverse depth
// 1/max + (1/min - 1/max) sigma. metadata_props carry what the network source needs to run the
// model without flags.
#pragma once

#include <filesystem>
#include <map>
#include <string>

#include "train/depth_net.h"

namespace hsdslam::train {

struct ExportOptions {
  int height = 96, width = 320;
  double min_depth = 0.1, max_depth = 100.0;
  double mean = 0.45, stddev = 0.225;  // after scaling pixels by 1/255, RGB order
  bool metric = true;                  // trained with metric poses or depth
  std::string description;             // free text: data, command
};

// The metadata_props written for `options` (keys of depth::OnnxMetadataKeys).
std::map<std::string, std::string> ExportMetadata(const ExportOptions& options);

// Writes `file`. Throws io::IoError naming the file when it cannot be written.
void ExportDepthNetOnnx(DepthNet& net, const ExportOptions& options,
                        const std::filesystem::path& file);

// Loads the weights of a model ExportDepthNetOnnx wrote (at any input size) into `net`, to start
// training from a shipped model. The export keeps only the full-resolution disparity head, so the
// coarser heads keep the weights `net` has. Throws io::IoError naming the file when it cannot be
// read or its convolutions are not this architecture's.
void ImportDepthNetOnnx(DepthNet& net, const std::filesystem::path& file);

}  // namespace hsdslam::train
