#include "train/onnx_export.h"

#include <onnx/onnx_pb.h>

#include <fstream>
#include <sstream>
#include <vector>

#include "io/error.h"

namespace hsdslam::train {
namespace {

class GraphWriter {
 public:
  explicit GraphWriter(onnx::GraphProto* graph) : graph_(graph) {}

  std::string Initializer(const std::string& name, const torch::Tensor& value) {
    const torch::Tensor t = value.detach().to(torch::kFloat).contiguous();
    onnx::TensorProto* init = graph_->add_initializer();
    init->set_name(name);
    init->set_data_type(onnx::TensorProto::FLOAT);
    for (int64_t d : t.sizes()) init->add_dims(d);
    init->set_raw_data(std::string(static_cast<const char*>(t.data_ptr()),
                                   static_cast<size_t>(t.numel()) * sizeof(float)));
    return name;
  }

  onnx::NodeProto* Node(const std::string& op, const std::vector<std::string>& inputs) {
    onnx::NodeProto* node = graph_->add_node();
    node->set_op_type(op);
    node->set_name(op + "_" + std::to_string(count_));
    for (const auto& in : inputs) node->add_input(in);
    node->add_output("t" + std::to_string(count_++));
    return node;
  }
  static const std::string& Out(const onnx::NodeProto* node) { return node->output(0); }

  std::string Conv(ConvRelu& layer, const std::string& x) {
    const std::string prefix = "w" + std::to_string(count_);
    const auto& conv = layer->conv;
    onnx::NodeProto* node = Node("Conv", {x, Initializer(prefix + "_weight", conv->weight),
                                          Initializer(prefix + "_bias", conv->bias)});
    Ints(node, "kernel_shape", {3, 3});
    Ints(node, "pads", {1, 1, 1, 1});
    const int64_t s = conv->options.stride()->at(0);
    Ints(node, "strides", {s, s});
    return layer->relu ? Out(Node("Relu", {Out(node)})) : Out(node);
  }

  std::string Upsample2(const std::string& x) {
    const std::string scales =
        Initializer("scales" + std::to_string(count_), torch::tensor({1.0f, 1.0f, 2.0f, 2.0f}));
    onnx::NodeProto* node = Node("Resize", {x, "", scales});
    String(node, "mode", "nearest");
    String(node, "coordinate_transformation_mode", "asymmetric");
    String(node, "nearest_mode", "floor");
    return Out(node);
  }

 private:
  static void Ints(onnx::NodeProto* node, const std::string& name, const std::vector<int64_t>& v) {
    onnx::AttributeProto* a = node->add_attribute();
    a->set_name(name);
    a->set_type(onnx::AttributeProto::INTS);
    for (int64_t x : v) a->add_ints(x);
  }
  static void String(onnx::NodeProto* node, const std::string& name, const std::string& v) {
    onnx::AttributeProto* a = node->add_attribute();
    a->set_name(name);
    a->set_type(onnx::AttributeProto::STRING);
    a->set_s(v);
  }
  onnx::GraphProto* graph_;
  int count_ = 0;
};

void SetShape(onnx::ValueInfoProto* value, const std::string& name,
              const std::vector<int64_t>& dims) {
  value->set_name(name);
  auto* tensor = value->mutable_type()->mutable_tensor_type();
  tensor->set_elem_type(onnx::TensorProto::FLOAT);
  for (int64_t d : dims) tensor->mutable_shape()->add_dim()->set_dim_value(d);
}

// The same layers in the same order as DepthNetImpl::forward, for the full-resolution output.
std::string WriteDepthNet(DepthNet& net, GraphWriter& g, const std::string& input) {
  std::vector<std::string> skips;
  std::string f = input;
  for (size_t i = 0; i < net->enc_a.size(); ++i) {
    f = g.Conv(net->enc_b[i], g.Conv(net->enc_a[i], f));
    skips.push_back(f);
  }
  for (size_t i = 0; i < net->dec_up.size(); ++i) {
    const size_t level = net->dec_up.size() - 1 - i;
    f = g.Upsample2(g.Conv(net->dec_up[i], f));
    if (level > 0) {
      onnx::NodeProto* cat = g.Node("Concat", {f, skips[level - 1]});
      onnx::AttributeProto* axis = cat->add_attribute();
      axis->set_name("axis");
      axis->set_type(onnx::AttributeProto::INT);
      axis->set_i(1);
      f = GraphWriter::Out(cat);
    }
    f = g.Conv(net->dec_merge[i], f);
  }
  return GraphWriter::Out(g.Node("Sigmoid", {g.Conv(net->disp_head[0], f)}));
}

// The convolutions in the order WriteDepthNet writes them.
std::vector<ConvRelu> ExportedConvs(DepthNet& net) {
  std::vector<ConvRelu> convs;
  for (size_t i = 0; i < net->enc_a.size(); ++i) {
    convs.push_back(net->enc_a[i]);
    convs.push_back(net->enc_b[i]);
  }
  for (size_t i = 0; i < net->dec_up.size(); ++i) {
    convs.push_back(net->dec_up[i]);
    convs.push_back(net->dec_merge[i]);
  }
  convs.push_back(net->disp_head[0]);
  return convs;
}

void CopyInitializer(const onnx::TensorProto& t, torch::Tensor& param,
                     const std::filesystem::path& file) {
  std::vector<int64_t> dims(t.dims().begin(), t.dims().end());
  const size_t bytes = static_cast<size_t>(param.numel()) * sizeof(float);
  if (t.data_type() != onnx::TensorProto::FLOAT || dims != param.sizes().vec() ||
      t.raw_data().size() != bytes) {
    throw io::IoError(file, "weight " + t.name() + " is not of this network's shape");
  }
  torch::NoGradGuard no_grad;
  param.copy_(torch::from_blob(const_cast<char*>(t.raw_data().data()), dims, torch::kFloat));
}

}  // namespace

void ImportDepthNetOnnx(DepthNet& net, const std::filesystem::path& file) {
  std::ifstream stream(file, std::ios::binary);
  onnx::ModelProto model;
  if (!stream || !model.ParseFromIstream(&stream)) {
    throw io::IoError(file, "cannot read it as an ONNX model");
  }
  std::map<std::string, const onnx::TensorProto*> initializers;
  for (const auto& t : model.graph().initializer()) initializers[t.name()] = &t;
  auto weight = [&](const std::string& name) -> const onnx::TensorProto& {
    const auto it = initializers.find(name);
    if (it == initializers.end()) throw io::IoError(file, "no initializer " + name);
    return *it->second;
  };
  std::vector<ConvRelu> convs = ExportedConvs(net);
  size_t next = 0;
  for (const auto& node : model.graph().node()) {
    if (node.op_type() != "Conv") continue;
    if (next == convs.size() || node.input_size() != 3) {
      throw io::IoError(file, "its convolutions are not those of the hsdslam depth network");
    }
    auto& conv = convs[next++]->conv;
    CopyInitializer(weight(node.input(1)), conv->weight, file);
    CopyInitializer(weight(node.input(2)), conv->bias, file);
  }
  if (next != convs.size()) {
    throw io::IoError(file, "it has " + std::to_string(next) + " convolutions, the network " +
                                std::to_string(convs.size()));
  }
}

std::map<std::string, std::string> ExportMetadata(const ExportOptions& o) {
  auto num = [](double v) {
    std::ostringstream s;
    s.precision(9);
    s << v;
    return s.str();
  };
  return {{"hsdslam.input_height", std::to_string(o.height)},
          {"hsdslam.input_width", std::to_string(o.width)},
          {"hsdslam.size_multiple", std::to_string(kSizeMultiple)},
          {"hsdslam.resize", "stretch"},
          {"hsdslam.channels", "rgb"},
          {"hsdslam.pixel_scale", num(1.0 / 255.0)},
          {"hsdslam.mean", num(o.mean) + "," + num(o.mean) + "," + num(o.mean)},
          {"hsdslam.std", num(o.stddev) + "," + num(o.stddev) + "," + num(o.stddev)},
          {"hsdslam.output", "inverse-depth"},
          {"hsdslam.metric", o.metric ? "true" : "false"},
          {"hsdslam.min_depth", num(o.min_depth)},
          {"hsdslam.max_depth", num(o.max_depth)}};
}

void ExportDepthNetOnnx(DepthNet& net, const ExportOptions& options,
                        const std::filesystem::path& file) {
  torch::NoGradGuard no_grad;
  onnx::ModelProto model;
  model.set_ir_version(7);
  model.set_producer_name("hsdslam train-depth");
  model.set_doc_string(options.description);
  onnx::OperatorSetIdProto* opset = model.add_opset_import();
  opset->set_domain("");
  opset->set_version(13);
  onnx::GraphProto* graph = model.mutable_graph();
  graph->set_name("hsdslam_depth");
  SetShape(graph->add_input(), "image", {1, 3, options.height, options.width});
  GraphWriter g(graph);
  const std::string sigma = WriteDepthNet(net, g, "image");
  const double lo = 1.0 / options.max_depth, hi = 1.0 / options.min_depth;
  const std::string scaled = GraphWriter::Out(g.Node(
      "Mul", {sigma, g.Initializer("inv_span", torch::tensor({static_cast<float>(hi - lo)}))}));
  onnx::NodeProto* out =
      g.Node("Add", {scaled, g.Initializer("inv_min", torch::tensor({static_cast<float>(lo)}))});
  out->set_output(0, "inverse_depth");
  SetShape(graph->add_output(), "inverse_depth", {1, 1, options.height, options.width});
  for (const auto& [key, value] : ExportMetadata(options)) {
    onnx::StringStringEntryProto* p = model.add_metadata_props();
    p->set_key(key);
    p->set_value(value);
  }
  std::ofstream stream(file, std::ios::binary | std::ios::trunc);
  if (!stream || !model.SerializeToOstream(&stream)) {
    throw io::IoError(file, "cannot write the ONNX model");
  }
}

}  // namespace hsdslam::train
