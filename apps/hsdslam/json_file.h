// JSON outputs of the commands (summary.json, --json files).
#pragma once

#include <filesystem>

#include <nlohmann/json.hpp>

namespace hsdslam::app {

// Writes `j` indented, creating the parent folder; io::IoError naming the file when it fails.
void WriteJsonFile(const std::filesystem::path& file, const nlohmann::json& j);

}  // namespace hsdslam::app
