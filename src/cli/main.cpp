// premamba: command-line entry point. One file per subcommand registers its flags.
#include <fmt/format.h>
#include <algorithm>
#include <csignal>
#include <string>

#include "cli/common.hpp"
#include "premamba/atomic_file.hpp"
#include "premamba/engine.hpp"
#include "premamba/error.hpp"
#include "premamba/tensors.hpp"

int main(int argc, char** argv) {
  using namespace premamba::cli;
  // Training walks large row-major arrays a row per step: it runs on huge pages (+1-4 % points/s
  // at 12-24 K crops). Only there: the restart loads LibTorch twice (about 0.3 s), which a short
  // derain or info would notice.
  if (std::any_of(argv + 1, argv + argc, [](const char* a) { return std::string(a) == "train"; }))
    premamba::restart_with_huge_pages(argv);
  premamba::configure_allocator();
  premamba::install_signal_cleanup();  // no OUT.tmp-* left by Ctrl-C or kill
  // A reader of standard output that goes away (`| head`) is an EPIPE write error, not a
  // signal: the writers throw BrokenPipe, the run ends quietly below, temporaries removed.
  std::signal(SIGPIPE, SIG_IGN);
  CLI::App app{"premamba: rain and snow removal for event-camera streams (PRE-Mamba in C++)"};
  app.require_subcommand(1);
  int threads = 0;
  app.add_option("--threads", threads,
                 "worker threads (default: $PREMAMBA_THREADS, else all cores)");
  std::string engine = premamba::to_string(premamba::inference_engine());
  app.add_option(
         "--engine", engine,
         "engine: fast (fused kernels for inference, the fused MS3M and MLP in "
         "training; default) or reference (the LibTorch modules); default $PREMAMBA_ENGINE, else "
         "fast")
      ->check(CLI::IsMember({"fast", "reference"}));
  app.set_version_flag("--version", "premamba 0.1.0");
  Command run;
  register_info(app, run);
  register_convert(app, run);
  register_render(app, run);
  register_derain(app, run);
  register_model_info(app, run);
  register_simulate(app, run);
  register_filter(app, run);
  register_eval(app, run);
  register_calibrate(app, run);
  register_average(app, run);
  register_train(app, run);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e);
  }
  try {
    premamba::configure_threads(threads);
    premamba::set_inference_engine(premamba::parse_inference_engine(engine));
    return run();
  } catch (const premamba::BrokenPipe&) {  // the reader downstream took what it wanted
    return 0;
  } catch (const premamba::OptionError& e) {  // named by its flag
    std::string flag = e.option();
    std::replace(flag.begin(), flag.end(), '_', '-');
    fmt::print(stderr, "premamba: error: --{} {}\n", flag, e.message());
    return 1;
  } catch (const std::exception& e) {
    fmt::print(stderr, "premamba: error: {}\n", e.what());
    return 1;
  }
}
