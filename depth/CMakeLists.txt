hsdslam_module(depth DEPS hsdslam::io hsdslam::geometry ${OpenCV_LIBS} spdlog::spdlog TEST_DEPS hsdslam::eval hsdslam::synth)
# libonnx (optional) reads an ONNX model's metadata_props: the input size, normalisation and
# output kind that train-depth's export records.
find_package(Protobuf QUIET)
find_package(ONNX QUIET)
if(Protobuf_FOUND AND ONNX_FOUND)
  target_link_libraries(hsdslam_depth PRIVATE onnx_proto protobuf::libprotobuf)
  target_compile_definitions(hsdslam_depth PRIVATE HSDSLAM_DEPTH_ONNX_METADATA=1)
  set(HSDSLAM_DEPTH_ONNX_METADATA ON PARENT_SCOPE)
else()
  target_compile_definitions(hsdslam_depth PRIVATE HSDSLAM_DEPTH_ONNX_METADATA=0)
  set(HSDSLAM_DEPTH_ONNX_METADATA OFF PARENT_SCOPE)
endif()
