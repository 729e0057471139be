// `--config FILE` and `--print-config` of the tracking commands. A command's configuration is one
// JSON object holding every option of the modules it runs (library names and values, "0 = auto"
// already resolved for the sequence). Precedence: the command's defaults, then the file (any
// subset of the keys), then the flags given on the command line. `--print-config` prints the
// effective configuration and exits; every run writes it to OUT/config.json, so that
// `--config OUT/config.json` repeats the run exactly.
#pragma once

#include <CLI/CLI.hpp>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

namespace hsdslam::app {

struct ConfigCli {
  std::string file;
  bool print = false;
};

void AddConfigOptions(CLI::App& sub, ConfigCli& config);

// `defaults`: the configuration the command resolves with no flag given; `from_flags`: with the
// flags as given. The file's keys replace the defaults (unknown keys are an error), then every
// value the flags changed relative to the defaults replaces those.
nlohmann::json EffectiveConfig(const nlohmann::json& defaults, const nlohmann::json& from_flags,
                               const std::string& file);

// Prints the configuration (for --print-config) on stdout.
void PrintConfig(const nlohmann::json& config);

}  // namespace hsdslam::app
