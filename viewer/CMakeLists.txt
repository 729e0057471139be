hsdslam_module(viewer DEPS hsdslam::eval hsdslam::io hsdslam::geometry ${OpenCV_LIBS}
  nlohmann_json::nlohmann_json spdlog::spdlog fmt::fmt)

# three.js (third_party/three) and the page template, compiled into the library: the program
# writes self-contained pages without any data files beside it.
set(viewer_asset_names ThreeModuleJs OrbitControlsJs ViewerTemplateHtml)
set(viewer_asset_files ${PROJECT_SOURCE_DIR}/third_party/three/three.module.min.js
  ${PROJECT_SOURCE_DIR}/third_party/three/OrbitControls.js
  ${CMAKE_CURRENT_SOURCE_DIR}/viewer_template.html)
# Commas, not semicolons, between the items: a semicolon would split the command line.
string(REPLACE ";" "," viewer_names_csv "${viewer_asset_names}")
string(REPLACE ";" "," viewer_files_csv "${viewer_asset_files}")
set(viewer_assets_cc ${CMAKE_CURRENT_BINARY_DIR}/viewer_assets.cc)
add_custom_command(OUTPUT ${viewer_assets_cc}
  COMMAND ${CMAKE_COMMAND} -DOUT=${viewer_assets_cc} -DNAMESPACE=hsdslam::viewer::assets
    -DNAMES=${viewer_names_csv} -DFILES=${viewer_files_csv}
    -P ${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake
  DEPENDS ${viewer_asset_files} ${PROJECT_SOURCE_DIR}/cmake/EmbedFiles.cmake
  COMMENT "Embedding three.js and the viewer page")
target_sources(hsdslam_viewer PRIVATE ${viewer_assets_cc})
