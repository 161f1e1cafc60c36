// The two programs of the command line (issue 34): `premamba`, the runtime binary, which links no
// LibTorch and starts in milliseconds, and `premamba-torch`, which links it and runs the commands
// that still need it. `premamba` hands those to `premamba-torch` (an exec with the same
// arguments, as git runs git-<cmd>), so the command line users know is one program.
#pragma once

#include <CLI/CLI.hpp>

#include <optional>
#include <string>
#include <vector>

#include "cli/common.hpp"

namespace premamba::cli {

/// A command premamba-torch runs: its name and the one-line summary both programs' help shows.
struct HandedOverCommand {
  const char* name;
  const char* summary;
};
const std::vector<HandedOverCommand>& handed_over_commands();
/// The summary of handed-over command `name` (throws std::out_of_range for another name).
const char* handed_over_summary(const std::string& name);

/// The subcommand named on the command line: the first argument that is neither a global flag
/// (--threads N, --engine E, their --flag=value forms) nor a flag's value; none when there is
/// none or when --help / --version come first.
std::optional<std::string> subcommand_in(int argc, char** argv);

/// Whether the run asks for the reference engine (--engine reference before the subcommand,
/// else $PREMAMBA_ENGINE): the LibTorch modules, which premamba-torch runs.
bool reference_engine_in(int argc, char** argv);

/// Where premamba-torch is: $PREMAMBA_EXEC_PATH/premamba-torch when that is set, else next to
/// the running program, else in ../libexec/premamba/ from its folder (an installed tree). Empty
/// when none exists; `tried` gets the places looked at.
std::string torch_program(std::vector<std::string>* tried = nullptr);

/// Replaces this process with premamba-torch and the same arguments. Returns only on failure
/// (1, after an error on stderr naming the command and the places tried).
int hand_over(const std::string& command, char** argv);

/// The global flags both programs take.
struct GlobalFlags {
  int threads = 0;
  std::string engine;
  /// --threads, --engine (default `engine_default`) and --version on `app`.
  void add_to(CLI::App& app, const std::string& engine_default);
};

/// What both programs do first: the allocator, the signal handlers that remove temporaries, and
/// SIGPIPE ignored (a reader of standard output that goes away is an EPIPE write error: the
/// writers throw BrokenPipe and the run ends quietly).
void start_process();

/// Parses argv into `app` and runs the chosen command after `configure()`: the exit status, with
/// errors reported on stderr as "premamba: error: ..." (an OptionError by its flag), a closed
/// pipe downstream a clean 0.
int parse_and_run(CLI::App& app, int argc, char** argv, const Command& run,
                  const std::function<void()>& configure);

}  // namespace premamba::cli
