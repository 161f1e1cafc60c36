// Regenerates the recordings in samples/ (made by our own code, never copied from elsewhere):
//   build/premamba_make_sample samples
#include <cstdio>
#include <string>

#include "premamba/io.hpp"
#include "premamba/toy_scene.hpp"

int main(int argc, char** argv) {
  const std::string dir = argc > 1 ? argv[1] : "samples";
  premamba::ToySceneOptions o;  // 346x260 (DAVIS346), 1 s, seed 1
  const premamba::EventBuffer ev = premamba::toy_rain_scene(o);
  premamba::write_events(dir + "/rainy_street.raw", ev);  // EVT 3.0, as Prophesee cameras write
  premamba::write_events(dir + "/rainy_street_labelled.npz", ev);  // with the rain labels
  std::printf("%zu events -> %s/rainy_street.raw, %s/rainy_street_labelled.npz\n", ev.size(),
              dir.c_str(), dir.c_str());
  return 0;
}
