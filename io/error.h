// The one exception type for unreadable or malformed input: its message names the file (and line).
#pragma once

#include <filesystem>
#include <stdexcept>
#include <string>

namespace hsdslam::io {

class IoError : public std::runtime_error {
 public:
  explicit IoError(const std::string& what) : std::runtime_error(what) {}
  IoError(const std::filesystem::path& file, const std::string& what)
      : std::runtime_error(file.string() + ": " + what) {}
  IoError(const std::filesystem::path& file, size_t line, const std::string& what)
      : std::runtime_error(file.string() + ":" + std::to_string(line) + ": " + what) {}
};

}  // namespace hsdslam::io
