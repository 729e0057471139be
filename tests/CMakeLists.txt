# System tests that cross modules (real data, the hsdslam program itself) live here; unit tests
# live beside their code.

# `hsdslam info` end to end: runs the built program.
add_executable(cli_info_tests cli_info_test.cc)
target_link_libraries(cli_info_tests PRIVATE hsdslam::io ${OpenCV_LIBS} hsdslam_testing GTest::gtest_main
  nlohmann_json::nlohmann_json hsdslam_options)
target_compile_definitions(cli_info_tests PRIVATE HSDSLAM_EXE="$<TARGET_FILE:hsdslam>")
add_dependencies(cli_info_tests hsdslam)
gtest_discover_tests(cli_info_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# `hsdslam eval` and `hsdslam eval-depth` end to end: runs the built program.
add_executable(cli_eval_tests cli_eval_test.cc)
target_link_libraries(cli_eval_tests PRIVATE hsdslam_testing GTest::gtest_main
  nlohmann_json::nlohmann_json hsdslam_options)
target_compile_definitions(cli_eval_tests PRIVATE HSDSLAM_BINARY="$<TARGET_FILE:hsdslam>")
add_dependencies(cli_eval_tests hsdslam)
gtest_discover_tests(cli_eval_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# `hsdslam eval-surface` end to end: writes PLY files and runs the built program.
add_executable(cli_eval_surface_tests cli_eval_surface_test.cc)
target_link_libraries(cli_eval_surface_tests PRIVATE hsdslam::io hsdslam::geometry hsdslam_testing
  GTest::gtest_main nlohmann_json::nlohmann_json hsdslam_options)
target_compile_definitions(cli_eval_surface_tests PRIVATE HSDSLAM_BINARY="$<TARGET_FILE:hsdslam>")
add_dependencies(cli_eval_surface_tests hsdslam)
gtest_discover_tests(cli_eval_surface_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# `hsdslam run` (the hybrid system) end to end on a drive the program renders.
add_executable(cli_run_tests cli_run_test.cc)
target_link_libraries(cli_run_tests PRIVATE hsdslam_testing GTest::gtest_main
  nlohmann_json::nlohmann_json hsdslam_options)
target_compile_definitions(cli_run_tests PRIVATE HSDSLAM_BINARY="$<TARGET_FILE:hsdslam>")
add_dependencies(cli_run_tests hsdslam)
gtest_discover_tests(cli_run_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# The sparse tracker on a drive the project renders itself (exact depth).
add_executable(sparse_rendered_tests sparse_rendered_test.cc)
target_link_libraries(sparse_rendered_tests PRIVATE hsdslam::sparse hsdslam::synth hsdslam::io hsdslam_testing
  GTest::gtest_main hsdslam_options)
gtest_discover_tests(sparse_rendered_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# Dense-only tracking on a rendered drive (the constant-velocity prior at driving speed).
add_executable(dense_rendered_tests dense_rendered_test.cc)
target_link_libraries(dense_rendered_tests PRIVATE hsdslam::dense hsdslam::synth hsdslam_testing
  GTest::gtest_main hsdslam_options)
gtest_discover_tests(dense_rendered_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# Faults a run survives (bad images, depth and LiDAR files, black frames, SIGINT), end to end.
add_executable(cli_faults_tests cli_faults_test.cc)
target_link_libraries(cli_faults_tests PRIVATE ${OpenCV_LIBS} hsdslam_testing GTest::gtest_main
  nlohmann_json::nlohmann_json hsdslam_options)
target_compile_definitions(cli_faults_tests PRIVATE HSDSLAM_BINARY="$<TARGET_FILE:hsdslam>")
add_dependencies(cli_faults_tests hsdslam)
gtest_discover_tests(cli_faults_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# --config / --print-config round trip of the tracking commands.
add_executable(cli_config_tests cli_config_test.cc)
target_link_libraries(cli_config_tests PRIVATE hsdslam_testing GTest::gtest_main
  nlohmann_json::nlohmann_json hsdslam_options)
target_compile_definitions(cli_config_tests PRIVATE HSDSLAM_BINARY="$<TARGET_FILE:hsdslam>"
  HSDSLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(cli_config_tests hsdslam)
gtest_discover_tests(cli_config_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# --save-map / --load-map / --localize end to end on a drive the program renders.
add_executable(cli_map_tests cli_map_test.cc)
target_link_libraries(cli_map_tests PRIVATE hsdslam::dense hsdslam_testing GTest::gtest_main
  nlohmann_json::nlohmann_json hsdslam_options)
target_compile_definitions(cli_map_tests PRIVATE HSDSLAM_BINARY="$<TARGET_FILE:hsdslam>")
add_dependencies(cli_map_tests hsdslam)
gtest_discover_tests(cli_map_tests DISCOVERY_TIMEOUT 60
  PROPERTIES ENVIRONMENT "HSDSLAM_SHARED=${HSDSLAM_SHARED_DIR}")

# The shipped depth network on a render it was not trained on.
add_executable(town_network_tests town_network_test.cc)
target_link_libraries(town_network_tests PRIVATE hsdslam_testing GTest::gtest_main
  nlohmann_json::nlohmann_json)
target_compile_definitions(town_network_tests PRIVATE HSDSLAM_BINARY="$<TARGET_FILE:hsdslam>"
  HSDSLAM_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(town_network_tests hsdslam)
gtest_discover_tests(town_network_tests DISCOVERY_TIMEOUT 60)
