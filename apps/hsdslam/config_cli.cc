#include "apps/hsdslam/config_cli.h"

#include <fstream>
#include <iostream>
#include <stdexcept>

#include "io/error.h"
#include "pipeline/options_json.h"

namespace hsdslam::app {

void AddConfigOptions(CLI::App& sub, ConfigCli& c) {
  sub.add_option("--config", c.file,
                 "JSON configuration (any subset of what --print-config prints); flags given on "
                 "the command line override it")
      ->check(CLI::ExistingFile);
  sub.add_flag("--print-config", c.print,
               "Print the effective configuration as JSON and exit (--out is then not written)");
}

nlohmann::json EffectiveConfig(const nlohmann::json& defaults, const nlohmann::json& from_flags,
                               const std::string& file) {
  nlohmann::json config = defaults;
  if (!file.empty()) {
    std::ifstream in(file);
    if (!in) throw io::IoError(file, "cannot read");
    nlohmann::json patch;
    try {
      patch = nlohmann::json::parse(in);
    } catch (const nlohmann::json::parse_error& e) {
      throw io::IoError(file, e.what());
    }
    pipeline::MergeKnownKeys(patch, "config", &config);
    if (config.value("command", "") != defaults.value("command", "")) {
      throw std::invalid_argument(file + ": a configuration of `" + config.value("command", "") +
                                  "`, not of `" + defaults.value("command", "") + "`");
    }
  }
  return config.patch(nlohmann::json::diff(defaults, from_flags));
}

void PrintConfig(const nlohmann::json& config) { std::cout << config.dump(2) << std::endl; }

}  // namespace hsdslam::app
