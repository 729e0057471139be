// Helpers shared by the tests: where the real data lives, and skipping with a clear message.
#pragma once

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <string>

#include <gtest/gtest.h>

#include "io/error.h"

namespace hsdslam::testing {

// Sanitizer builds run several times slower; heavy system tests shrink their workload there while
// the Release run keeps the full check.
#if defined(__SANITIZE_ADDRESS__) || defined(__SANITIZE_THREAD__)
inline constexpr bool kSanitizerBuild = true;
#else
inline constexpr bool kSanitizerBuild = false;
#endif

// The folder with data/ and models/. HSDSLAM_SHARED overrides the build-time default (../shared).
inline std::filesystem::path SharedDir() {
  if (const char* env = std::getenv("HSDSLAM_SHARED"); env != nullptr && *env != '\0') {
    return env;
  }
  return HSDSLAM_DEFAULT_SHARED_DIR;
}

inline std::filesystem::path SharedData(const std::string& relative) {
  return SharedDir() / "data" / relative;
}

// A scratch folder unique to the running test, removed before use.
inline std::filesystem::path TempDir(const std::string& tag) {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  std::string name = std::string(info->test_suite_name()) + "_" + info->name() + "_" + tag;
  for (char& c : name) {
    if (c == '/') c = '_';
  }
  auto dir = std::filesystem::temp_directory_path() / "hsdslam_tests" / name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir;
}

// The whole file as bytes ("" when it cannot be read).
inline std::string ReadFileBytes(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// The message of the io::IoError that `fn` throws; a test failure (and "") when it throws none.
template <typename Fn>
std::string IoErrorOf(Fn&& fn) {
  try {
    fn();
  } catch (const io::IoError& e) {
    return e.what();
  }
  ADD_FAILURE() << "no IoError thrown";
  return "";
}

}  // namespace hsdslam::testing

// Skips (never passes silently) when a folder of the real data is missing.
#define HSDSLAM_REQUIRE_DATA(path)                                                     \
  do {                                                                                 \
    if (!std::filesystem::exists(path)) {                                              \
      GTEST_SKIP() << "real data not found at " << (path)                             \
                   << " (set HSDSLAM_SHARED to the folder holding data/ and models/)"; \
    }                                                                                  \
  } while (0)
