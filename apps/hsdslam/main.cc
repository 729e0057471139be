// hsdslam: dense monocular SLAM for driving. One program, one subcommand per job.
#include <spdlog/spdlog.h>

#include <exception>
#include <iostream>

#include "apps/hsdslam/commands.h"

namespace hsdslam::app {

void RunCommand(const std::function<int()>& body) {
  int code = 0;
  try {
    code = body();
  } catch (const CLI::Error&) {
    throw;
  } catch (const std::exception& e) {
    std::cerr << "error: " << e.what() << std::endl;
    code = 1;
  }
  if (code != 0) throw CLI::RuntimeError(code);
}

}  // namespace hsdslam::app

int main(int argc, char** argv) {
  CLI::App app{"hsdslam: hybrid sparse-dense monocular SLAM for driving scenes"};
  app.require_subcommand(1);
  app.set_version_flag("--version", "hsdslam 0.1.0");
  bool verbose = false;
  app.add_flag("-v,--verbose", verbose, "Print debug messages");
  app.parse_complete_callback(
      [&] { spdlog::set_level(verbose ? spdlog::level::debug : spdlog::level::info); });
  spdlog::set_pattern("[%H:%M:%S.%e] [%^%l%$] %v");

  hsdslam::app::AddInfoCommand(app);
  hsdslam::app::AddEvalCommand(app);
  hsdslam::app::AddEvalDepthCommand(app);
  hsdslam::app::AddEvalSurfaceCommand(app);
  hsdslam::app::AddSynthCommand(app);
  hsdslam::app::AddVocabCommand(app);
  hsdslam::app::AddDepthCommand(app);
  hsdslam::app::AddSparseCommand(app);
  hsdslam::app::AddRunCommand(app);
  hsdslam::app::AddDenseCommand(app);
  hsdslam::app::AddMapCommand(app);
  hsdslam::app::AddViewCommand(app);
  hsdslam::app::AddTrainDepthCommand(app);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);  // a CLI::RuntimeError from RunCommand returns its code silently
  }
  return 0;
}
