#include "cli/app.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <stdexcept>

#include "premamba/atomic_file.hpp"
#include "premamba/error.hpp"
#include "premamba/process.hpp"

namespace premamba::cli {

namespace fs = std::filesystem;

const std::vector<HandedOverCommand>& handed_over_commands() {
  static const std::vector<HandedOverCommand> commands = {
      {"model-info", "describe a PRE-Mamba checkpoint and count the FLOPs of one sample"},
      {"simulate", "render labelled rain (or snow) events into a clean video (EventRain layout)"},
      {"eval", "SR / NR / DA of the model and the filters on labelled data (the paper's tables)"},
      {"calibrate",
       "choose a model's rain threshold on labelled validation data and store it in the "
       "checkpoint"},
      {"average",
       "average the weights of checkpoints of one model (a model soup); calibrate the result"},
      {"train", "train PRE-Mamba (the official synthetic recipe; JSON config, flags override)"},
  };
  return commands;
}

const char* handed_over_summary(const std::string& name) {
  for (const HandedOverCommand& c : handed_over_commands())
    if (name == c.name) return c.summary;
  throw std::out_of_range("no handed-over command '" + name + "'");
}

bool reference_engine_in(int argc, char** argv) {
  std::string engine;
  if (const char* e = std::getenv("PREMAMBA_ENGINE")) engine = e;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--threads" || a == "--engine") {
      if (a == "--engine" && i + 1 < argc) engine = argv[i + 1];
      ++i;  // its value
    } else if (a.rfind("--engine=", 0) == 0) {
      engine = a.substr(9);
    } else if (a.empty() || a[0] != '-') {
      break;  // the subcommand: the global flags end here
    }
  }
  return engine == "reference";
}

std::optional<std::string> subcommand_in(int argc, char** argv) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--threads" || a == "--engine") {
      ++i;  // its value
      continue;
    }
    if (a.rfind("--threads=", 0) == 0 || a.rfind("--engine=", 0) == 0) continue;
    if (a == "-h" || a == "--help" || a == "--version") return std::nullopt;
    if (!a.empty() && a[0] == '-') continue;  // a flag CLI11 will report
    return a;
  }
  return std::nullopt;
}

std::string torch_program(std::vector<std::string>* tried) {
  std::vector<fs::path> places;
  if (const char* e = std::getenv("PREMAMBA_EXEC_PATH"); e && *e)
    places.push_back(fs::path(e) / "premamba-torch");
  std::error_code ec;
  const fs::path self = fs::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    places.push_back(self.parent_path() / "premamba-torch");
    places.push_back(self.parent_path().parent_path() / "libexec" / "premamba" / "premamba-torch");
  }
  for (const fs::path& p : places) {
    if (tried) tried->push_back(p.string());
    if (::access(p.c_str(), X_OK) == 0) return p.string();
  }
  return "";
}

int hand_over(const std::string& command, char** argv) {
  std::vector<std::string> tried;
  const std::string program = torch_program(&tried);
  if (program.empty()) {
    std::string places;
    for (const std::string& t : tried) places += (places.empty() ? "" : ", ") + t;
    fmt::print(stderr,
               "premamba: error: '{}' runs in premamba-torch (the LibTorch program), which is "
               "not installed: looked for {}\n",
               command, places.empty() ? "it nowhere (no /proc/self/exe)" : places);
    return 1;
  }
  argv[0] = const_cast<char*>(program.c_str());
  execv(program.c_str(), argv);
  fmt::print(stderr, "premamba: error: '{}': cannot run {}: {}\n", command, program,
             std::strerror(errno));
  return 1;
}

void GlobalFlags::add_to(CLI::App& app, const std::string& engine_default) {
  engine = engine_default;
  app.add_option("--threads", threads,
                 "worker threads (default: $PREMAMBA_THREADS, else all cores)");
  app.add_option(
         "--engine", engine,
         "engine: fast (fused kernels for inference, the fused MS3M and MLP in "
         "training; default) or reference (the LibTorch modules); default $PREMAMBA_ENGINE, else "
         "fast")
      ->check(CLI::IsMember({"fast", "reference"}));
  app.set_version_flag("--version", "premamba 0.1.0");
}

void start_process() {
  configure_allocator();
  install_signal_cleanup();  // no OUT.tmp-* left by Ctrl-C or kill
  std::signal(SIGPIPE, SIG_IGN);
}

int parse_and_run(CLI::App& app, int argc, char** argv, const Command& run,
                  const std::function<void()>& configure) {
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  try {
    configure();
    return run();
  } catch (const BrokenPipe&) {  // the reader downstream took what it wanted
    return 0;
  } catch (const OptionError& e) {  // named by its flag
    std::string flag = e.option();
    std::replace(flag.begin(), flag.end(), '_', '-');
    fmt::print(stderr, "premamba: error: --{} {}\n", flag, e.message());
    return 1;
  } catch (const std::exception& e) {
    fmt::print(stderr, "premamba: error: {}\n", e.what());
    return 1;
  }
}

}  // namespace premamba::cli
