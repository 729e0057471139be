# train/: depth-network training with libtorch and its ONNX export (built when HSDSLAM_HAVE_TORCH).
# Not installed with the other modules: a consumer of hsdslam's package would need libtorch too.
file(GLOB train_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
file(GLOB train_tests CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*_test.cc)
list(REMOVE_ITEM train_srcs ${train_tests} "")
add_library(hsdslam_train STATIC ${train_srcs})
add_library(hsdslam::train ALIAS hsdslam_train)
target_include_directories(hsdslam_train PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(hsdslam_train PUBLIC hsdslam::io hsdslam::geometry hsdslam::depth
  ${OpenCV_LIBS} spdlog::spdlog PRIVATE ${TORCH_LIBRARIES} onnx_proto protobuf::libprotobuf
  hsdslam_options)
target_compile_definitions(hsdslam_train INTERFACE HSDSLAM_HAVE_TORCH=1)
if(HSDSLAM_BUILD_TESTS AND train_tests)
  add_executable(train_tests ${train_tests})
  target_link_libraries(train_tests PRIVATE hsdslam_train ${TORCH_LIBRARIES} onnx_proto
    hsdslam_testing GTest::gtest_main hsdslam_options)
  gtest_discover_tests(train_tests DISCOVERY_TIMEOUT 120
    PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")
endif()
