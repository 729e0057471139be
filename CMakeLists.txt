cmake_minimum_required(VERSION 3.22)
project(hsdslam VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(HSDSLAM_WERROR "Treat warnings as errors" OFF)
option(HSDSLAM_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer" OFF)
option(HSDSLAM_TSAN "Build with ThreadSanitizer (not together with HSDSLAM_SANITIZE)" OFF)
option(HSDSLAM_BUILD_TESTS "Build the tests" ON)
option(HSDSLAM_BUILD_BENCHMARKS "Build the Google benchmarks" ON)
# train/ (hsdslam train-depth, ONNX export) needs libtorch and libonnx. AUTO: on when both are
# found, off in sanitizer builds (libtorch is not built with them, and its TUs are slow to build).
set(HSDSLAM_WITH_TORCH AUTO CACHE STRING "Build train/ with libtorch + libonnx: AUTO, ON or OFF")

include(cmake/HsdslamHelpers.cmake)

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(OpenCV 4 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d dnn)
find_package(TBB REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(spdlog REQUIRED)
find_package(fmt REQUIRED)
find_package(Ceres REQUIRED)
find_package(nanoflann REQUIRED)

set(HSDSLAM_SHARED_DIR "${PROJECT_SOURCE_DIR}/../shared" CACHE PATH
  "Folder with the real data sets (data/, models/); tests skip when it is absent")

if(HSDSLAM_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  include(GoogleTest)
  add_library(hsdslam_testing INTERFACE)
  target_include_directories(hsdslam_testing INTERFACE ${PROJECT_SOURCE_DIR})
  target_compile_definitions(hsdslam_testing INTERFACE
    HSDSLAM_DEFAULT_SHARED_DIR="${HSDSLAM_SHARED_DIR}")
endif()
if(HSDSLAM_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
endif()

# One library per responsibility; the pipeline composes them.
add_subdirectory(geometry)
add_subdirectory(io)
add_subdirectory(eval)
add_subdirectory(sparse)
add_subdirectory(depth)
add_subdirectory(dense)
find_package(embree 3 REQUIRED)  # ray casting in synth/
add_subdirectory(synth)
add_subdirectory(pipeline)  # composes sparse and dense
add_subdirectory(viewer)  # the run's outputs as one HTML page
include(cmake/HsdslamTorch.cmake)  # sets HSDSLAM_HAVE_TORCH
if(HSDSLAM_HAVE_TORCH)
  add_subdirectory(train)
endif()

# Libraries the hsdslam program links; each module adds itself above the apps.
set(HSDSLAM_APP_LIBS hsdslam::geometry hsdslam::io hsdslam::sparse hsdslam::depth hsdslam::eval hsdslam::dense hsdslam::synth hsdslam::pipeline hsdslam::viewer)
if(HSDSLAM_HAVE_TORCH)
  list(APPEND HSDSLAM_APP_LIBS hsdslam::train)
endif()
add_subdirectory(apps)
install(TARGETS hsdslam RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# cmake --install: hsdslamConfig.cmake finds the dependencies and imports hsdslam::<module>.
include(CMakePackageConfigHelpers)
set(HSDSLAM_CMAKE_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/hsdslam)
install(EXPORT hsdslamTargets NAMESPACE hsdslam:: DESTINATION ${HSDSLAM_CMAKE_DIR})
configure_package_config_file(cmake/hsdslamConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/hsdslamConfig.cmake INSTALL_DESTINATION ${HSDSLAM_CMAKE_DIR})
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/hsdslamConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/hsdslamConfig.cmake
  ${CMAKE_CURRENT_BINARY_DIR}/hsdslamConfigVersion.cmake DESTINATION ${HSDSLAM_CMAKE_DIR})
if(HSDSLAM_BUILD_TESTS)
  add_subdirectory(tests)
endif()
if(HSDSLAM_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()
