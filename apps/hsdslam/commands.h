// The subcommands of the `hsdslam` program. Each Add*Command registers one subcommand whose
// callback runs it through RunCommand.
#pragma once

#include <CLI/CLI.hpp>
#include <functional>
#include <string>

namespace hsdslam::app {

void AddInfoCommand(CLI::App& app);
void AddEvalCommand(CLI::App& app);
void AddEvalDepthCommand(CLI::App& app);
void AddEvalSurfaceCommand(CLI::App& app);
void AddSynthCommand(CLI::App& app);
void AddVocabCommand(CLI::App& app);
void AddDepthCommand(CLI::App& app);
void AddDenseCommand(CLI::App& app);
void AddSparseCommand(CLI::App& app);
void AddRunCommand(CLI::App& app);
void AddMapCommand(CLI::App& app);
void AddViewCommand(CLI::App& app);
// Built in every configuration; without libtorch it only explains how to get it.
void AddTrainDepthCommand(CLI::App& app);

// Runs a command body: an exception becomes one "error: ..." line on stderr and exit status 1
// (thrown on as CLI::RuntimeError so that main returns it); a non-zero return is passed on too.
void RunCommand(const std::function<int()>& body);

}  // namespace hsdslam::app
