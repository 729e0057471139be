// PLACEHOLDER (being written): replace this whole file.
#include "apps/hsdslam/commands.h"

namespace hsdslam::app {

void AddInfoCommand(CLI::App& app) {
  auto* sub = app.add_subcommand("info", "(not yet available)");
  sub->callback([] { RunCommand([] { throw std::runtime_error("not yet available"); return 1; }); });
}

}  // namespace hsdslam::app
