// premamba, the runtime binary: links no LibTorch. It runs the commands that need no model here
// and hands the others to premamba-torch (cli/app.hpp). One file per subcommand registers its
// flags.
#include <cstdlib>
#include <string>

#include "cli/app.hpp"
#include "premamba/engine.hpp"
#include "premamba/process.hpp"

int main(int argc, char** argv) {
  using namespace premamba::cli;
  if (const std::optional<std::string> name = subcommand_in(argc, argv)) {
    for (const HandedOverCommand& c : handed_over_commands())
      if (*name == c.name) return hand_over(*name, argv);
    if (*name == "derain" && reference_engine_in(argc, argv)) return hand_over(*name, argv);
  }
  start_process();
  CLI::App app{"premamba: rain and snow removal for event-camera streams (PRE-Mamba in C++)",
               "premamba"};
  app.require_subcommand(1);
  GlobalFlags global;
  const char* engine = std::getenv("PREMAMBA_ENGINE");
  global.add_to(app, engine && *engine ? engine : "fast");
  Command run;
  register_info(app, run);
  register_convert(app, run);
  register_render(app, run);
  register_filter(app, run);
  register_derain(app, run);
  // Listed in --help; never parsed here (handed over above).
  for (const HandedOverCommand& c : handed_over_commands())
    app.add_subcommand(c.name, c.summary)->allow_extras()->prefix_command();
  return parse_and_run(app, argc, argv, run, [&] {
    premamba::configure_runtime_threads(global.threads);
    premamba::set_inference_engine(premamba::parse_inference_engine(global.engine));
  });
}
