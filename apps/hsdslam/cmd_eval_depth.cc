// PLACEHOLDER (being written): replace this whole file.
#include "apps/hsdslam/commands.h"

namespace hsdslam::app {

void AddEvalDepthCommand(CLI::App& app) {
  auto* sub = app.add_subcommand("eval-depth", "(not yet available)");
  sub->callback([] { RunCommand([] { throw std::runtime_error("not yet available"); return 1; }); });
}

}  // namespace hsdslam::app
