# A program outside the project that uses the installed hsdslam libraries:
#   cmake -S examples -B build-example -DCMAKE_PREFIX_PATH=/path/to/install && cmake --build build-example
cmake_minimum_required(VERSION 3.22)
project(hsdslam_example LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

find_package(hsdslam 0.1 REQUIRED)
add_executable(hybrid_on_sequence hybrid_on_sequence.cc)
target_link_libraries(hybrid_on_sequence PRIVATE hsdslam::pipeline)
