// Regenerates the recordings in samples/ (made by our own code, never copied from elsewhere):
//   build/premamba_make_sample samples          (samples/rainy_street.raw, .npz)
//   build/premamba_make_sample --bench FILE     (the ~1 M-event benchmark recording)
#include <cstdio>
#include <string>

#include "premamba/io.hpp"
#include "premamba/toy_scene.hpp"

int main(int argc, char** argv) {
  if (argc == 3 && std::string(argv[1]) == "--bench") {
    // The benchmark recording of docs/benchmarks.md: the same scene, ~1 M events (7.3 s).
    premamba::ToySceneOptions o;
    o.duration_us = 7300000;
    const premamba::EventBuffer ev = premamba::toy_rain_scene(o);
    premamba::write_events(argv[2], ev);
    std::printf("%zu events -> %s\n", ev.size(), argv[2]);
    return 0;
  }
  const std::string dir = argc > 1 ? argv[1] : "samples";
  premamba::ToySceneOptions o;  // 346x260 (DAVIS346), 1 s, seed 1
  const premamba::EventBuffer ev = premamba::toy_rain_scene(o);
  premamba::write_events(dir + "/rainy_street.raw", ev);  // EVT 3.0, as Prophesee cameras write
  premamba::write_events(dir + "/rainy_street_labelled.npz", ev);  // with the rain labels
  std::printf("%zu events -> %s/rainy_street.raw, %s/rainy_street_labelled.npz\n", ev.size(),
              dir.c_str(), dir.c_str());
  return 0;
}
