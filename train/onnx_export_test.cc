#include "train/onnx_export.h"

#include <gtest/gtest.h>

#include <onnx/onnx_pb.h>

#include <cstring>
#include <fstream>
#include <functional>
#include <opencv2/imgproc.hpp>

#include "depth/onnx_depth_network.h"
#include "io/error.h"
#include "tests/testing.h"

namespace hsdslam::train {
namespace {

namespace fs = std::filesystem;

TEST(OnnxExportTest, CvDnnAgreesWithLibtorchAndReadsTheMetadata) {
  torch::set_num_threads(1);
  torch::manual_seed(3);
  DepthNet net;
  net->eval();
  // Larger biases than the initialisation so that the sigmoid is not stuck near 0.5.
  for (auto& p : net->parameters()) p.data().mul_(1.5);
  ExportOptions e;
  e.height = 64;
  e.width = 96;
  e.min_depth = 0.5;
  e.max_depth = 80.0;
  const fs::path file = hsdslam::testing::TempDir("onnx") / "depth.onnx";
  ExportDepthNetOnnx(net, e, file);

  depth::OnnxDepthOptions o = depth::DefaultOnnxOptions(file);
  if (!depth::CanReadOnnxMetadata()) GTEST_SKIP() << "built without libonnx: no metadata";
  EXPECT_EQ(o.input_height, 64);
  EXPECT_EQ(o.input_width, 96);
  EXPECT_EQ(o.output, depth::OutputKind::kInverseDepth);
  EXPECT_TRUE(o.metric);
  EXPECT_DOUBLE_EQ(o.min_depth, 0.5);
  EXPECT_DOUBLE_EQ(o.max_depth, 80.0);
  EXPECT_NEAR(o.mean[1], 0.45, 1e-9);
  EXPECT_NEAR(o.stddev[2], 0.225, 1e-9);
  EXPECT_EQ(o.channels, depth::ChannelOrder::kRGB);
  depth::OnnxDepthNetwork onnx(o);

  const torch::Tensor x = torch::randn({1, 3, 64, 96});
  const torch::Tensor expected = 1.0 / SigmoidToDepth(net->forward(x)[0], 0.5, 80.0);
  cv::Mat blob(std::vector<int>{1, 3, 64, 96}, CV_32F);
  std::memcpy(blob.data, x.data_ptr<float>(), sizeof(float) * static_cast<size_t>(x.numel()));
  const cv::Mat out = onnx.Forward(blob);
  ASSERT_EQ(out.rows, 64);
  ASSERT_EQ(out.cols, 96);
  const torch::Tensor got = torch::from_blob(out.data, {1, 1, 64, 96}).clone();
  EXPECT_LT((got - expected).abs().max().item<double>(), 1e-4);
  EXPECT_GT(expected.max().item<double>() - expected.min().item<double>(), 1e-2);

  // The whole path: an 8-bit image through the metadata's pre-processing gives the same depth.
  cv::Mat image(64, 96, CV_8UC3);
  cv::randu(image, 0, 255);
  cv::Mat rgb;
  cv::cvtColor(image, rgb, cv::COLOR_BGR2RGB);
  rgb.convertTo(rgb, CV_32FC3, 1.0 / 255);
  const torch::Tensor input =
      (torch::from_blob(rgb.data, {1, 64, 96, 3}).permute({0, 3, 1, 2}) - 0.45) / 0.225;
  const torch::Tensor depth = SigmoidToDepth(net->forward(input)[0], 0.5, 80.0);
  const cv::Mat d = onnx.Infer(image).depth;
  const torch::Tensor got_depth = torch::from_blob(d.data, {1, 1, 64, 96}).clone();
  EXPECT_LT(((got_depth - depth).abs() / depth).max().item<double>(), 1e-4);
}

TEST(OnnxExportTest, ImportLoadsTheExportedWeights) {
  torch::set_num_threads(1);
  torch::manual_seed(3);
  DepthNet trained;
  for (auto& p : trained->parameters()) p.data().mul_(1.5);
  ExportOptions e;
  e.height = 64;
  e.width = 96;
  const fs::path dir = hsdslam::testing::TempDir("onnx_import");
  ExportDepthNetOnnx(trained, e, dir / "depth.onnx");

  torch::manual_seed(4);
  DepthNet fresh;
  const torch::Tensor coarse_head = fresh->disp_head[1]->conv->weight.clone();
  ImportDepthNetOnnx(fresh, dir / "depth.onnx");
  torch::NoGradGuard no_grad;
  // Another input size than the export's: the weights do not depend on it.
  const torch::Tensor x = torch::randn({2, 3, 96, 128});
  const torch::Tensor a = trained->forward(x)[0], b = fresh->forward(x)[0];
  EXPECT_EQ((a - b).abs().max().item<double>(), 0.0);
  EXPECT_TRUE(torch::equal(fresh->disp_head[1]->conv->weight, coarse_head));
  EXPECT_FALSE(torch::equal(trained->disp_head[1]->conv->weight, coarse_head));
}

TEST(OnnxExportTest, ImportOfAFileThatIsNotOursNamesIt) {
  const fs::path dir = hsdslam::testing::TempDir("onnx_import_bad");
  DepthNet net;
  const fs::path garbage = dir / "garbage.onnx";
  std::ofstream(garbage) << "not a model";
  const std::string error = hsdslam::testing::IoErrorOf([&] { ImportDepthNetOnnx(net, garbage); });
  EXPECT_NE(error.find("garbage.onnx"), std::string::npos) << error;
  EXPECT_THROW(ImportDepthNetOnnx(net, dir / "missing.onnx"), std::exception);
  // Valid ONNX files of another network: a weight of another shape, a convolution fewer.
  ExportOptions e;
  e.height = 32;
  e.width = 32;
  ExportDepthNetOnnx(net, e, dir / "ours.onnx");
  auto edited = [&](const std::string& name, const std::function<void(onnx::ModelProto&)>& edit) {
    onnx::ModelProto model;
    std::ifstream in(dir / "ours.onnx", std::ios::binary);
    EXPECT_TRUE(model.ParseFromIstream(&in));
    edit(model);
    std::ofstream out(dir / name, std::ios::binary);
    model.SerializeToOstream(&out);
    return dir / name;
  };
  const fs::path reshaped = edited("reshaped.onnx", [](onnx::ModelProto& m) {
    m.mutable_graph()->mutable_initializer(0)->set_dims(0, 7);
  });
  EXPECT_THROW(ImportDepthNetOnnx(net, reshaped), io::IoError);
  const fs::path shorter = edited("shorter.onnx", [](onnx::ModelProto& m) {
    auto* nodes = m.mutable_graph()->mutable_node();
    for (int i = nodes->size() - 1; i >= 0; --i) {
      if (nodes->Get(i).op_type() == "Conv") {
        nodes->DeleteSubrange(i, 1);
        break;
      }
    }
  });
  EXPECT_THROW(ImportDepthNetOnnx(net, shorter), io::IoError);
}

}  // namespace
}  // namespace hsdslam::train
