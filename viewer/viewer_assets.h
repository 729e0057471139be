// Files compiled into the library at build time (viewer/CMakeLists.txt, cmake/EmbedFiles.cmake).
#pragma once

#include <string_view>

namespace hsdslam::viewer::assets {

std::string_view ThreeModuleJs();       // third_party/three/three.module.min.js
std::string_view OrbitControlsJs();     // third_party/three/OrbitControls.js
std::string_view ViewerTemplateHtml();  // viewer/viewer_template.html

}  // namespace hsdslam::viewer::assets
