// premamba-torch: the program that links LibTorch, for the commands that still need it (the
// model commands, training). `premamba` runs it for those (cli/app.hpp); run directly, it takes
// every command.
#include <algorithm>
#include <string>

#include "cli/app.hpp"
#include "cli/model_flags.hpp"
#include "premamba/engine.hpp"
#include "premamba/tensors.hpp"

int main(int argc, char** argv) {
  using namespace premamba::cli;
  // Training walks large row-major arrays a row per step: it runs on huge pages (+1-4 % points/s
  // at 12-24 K crops). Only there: the restart loads LibTorch twice (about 0.3 s), which a short
  // derain or info would notice.
  if (subcommand_in(argc, argv) == std::optional<std::string>("train"))
    premamba::restart_with_huge_pages(argv);
  start_process();
  reference_derainer() = [](const std::string& model, const premamba::DerainerOptions& o) {
    return std::make_unique<premamba::Derainer>(premamba::load_calibrated_model(model), o);
  };
  CLI::App app{"premamba: rain and snow removal for event-camera streams (PRE-Mamba in C++)",
               "premamba"};
  app.require_subcommand(1);
  GlobalFlags global;
  global.add_to(app, premamba::to_string(premamba::inference_engine()));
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
  return parse_and_run(app, argc, argv, run, [&] {
    premamba::configure_threads(global.threads);
    premamba::set_inference_engine(premamba::parse_inference_engine(global.engine));
  });
}
