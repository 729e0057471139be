# Google benchmarks, one executable per stage; results go into docs/BENCHMARKS.md.

add_executable(synth_benchmark synth_benchmark.cc)
target_link_libraries(synth_benchmark PRIVATE hsdslam::synth benchmark::benchmark hsdslam_options)

add_executable(orb_benchmark orb_benchmark.cc)
target_link_libraries(orb_benchmark PRIVATE hsdslam::sparse benchmark::benchmark hsdslam_options)
target_compile_definitions(orb_benchmark PRIVATE HSDSLAM_DEFAULT_SHARED_DIR="${HSDSLAM_SHARED_DIR}")

add_executable(depth_benchmark depth_benchmark.cc)
target_link_libraries(depth_benchmark PRIVATE hsdslam::depth benchmark::benchmark hsdslam_options)
target_compile_definitions(depth_benchmark PRIVATE HSDSLAM_DEFAULT_SHARED_DIR="${HSDSLAM_SHARED_DIR}"
  HSDSLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

add_executable(dense_benchmark dense_benchmark.cc)
target_link_libraries(dense_benchmark PRIVATE hsdslam::dense benchmark::benchmark hsdslam_options)

add_executable(sparse_benchmark sparse_benchmark.cc)
target_link_libraries(sparse_benchmark PRIVATE hsdslam::sparse benchmark::benchmark hsdslam_options)
target_compile_definitions(sparse_benchmark PRIVATE HSDSLAM_DEFAULT_SHARED_DIR="${HSDSLAM_SHARED_DIR}")

if(HSDSLAM_HAVE_TORCH)
  # Inference cost of train-depth's network through cv::dnn, and the cost of one training step.
  add_executable(train_benchmark train_benchmark.cc)
  target_link_libraries(train_benchmark PRIVATE hsdslam::train ${TORCH_LIBRARIES}
    benchmark::benchmark hsdslam_options)
endif()
