file(GLOB app_srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/hsdslam/*.cc)
add_executable(hsdslam ${app_srcs})
target_link_libraries(hsdslam PRIVATE ${HSDSLAM_APP_LIBS} CLI11::CLI11 spdlog::spdlog fmt::fmt
  nlohmann_json::nlohmann_json hsdslam_options)
