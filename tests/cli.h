// Running the built `hsdslam` program from a system test, as a user runs it. The test target
// defines HSDSLAM_BINARY (the program's path).
#pragma once

#include <filesystem>
#include <fstream>
#include <string>

#include <nlohmann/json.hpp>

#include "tests/shell.h"

namespace hsdslam::testing {

// stdout and stderr together.
inline CliResult RunHsdslam(const std::string& args) {
  return RunShell(std::string(HSDSLAM_BINARY) + " " + args + " 2>&1");
}

inline std::string Quote(const std::filesystem::path& p) { return "'" + p.string() + "'"; }

inline nlohmann::json ReadJson(const std::filesystem::path& file) {
  std::ifstream in(file);
  return nlohmann::json::parse(in);
}

}  // namespace hsdslam::testing
