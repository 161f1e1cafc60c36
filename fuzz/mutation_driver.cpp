// Stand-alone driver for the fuzz targets when libFuzzer is not used: seeds are files written by
// our own writers (plus ../shared recordings of the same format), mutated at random (bit flips,
// byte overwrites, insertions, deletions, truncation, splices) for a bounded time.
//   fuzz_evt3 --seconds 5              run
//   fuzz_evt3 --write-seeds DIR        write the seed corpus for libFuzzer (scripts/fuzz.sh)
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "premamba/io.hpp"
#include "premamba/toy_scene.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);

namespace {

std::vector<uint8_t> file_bytes(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return {std::istreambuf_iterator<char>(f), {}};
}

std::vector<std::vector<uint8_t>> make_seeds(const std::string& fmt) {
  namespace fs = std::filesystem;
  std::vector<std::vector<uint8_t>> seeds;
  const fs::path tmp =
      fs::temp_directory_path() / ("premamba-fuzz-seed-" + fmt + "-" + std::to_string(::getpid()));
  premamba::WriteOptions wo;
  wo.format = premamba::parse_format(fmt);
  for (int k = 0; k < 3; ++k) {
    premamba::ToySceneOptions o;
    o.geometry = {64, 48};
    o.duration_us = 20000 * (k + 1);
    o.seed = uint64_t(k + 1);
    const auto ev = premamba::toy_rain_scene(o);
    wo.compress = k != 1;
    premamba::write_events(tmp.string(), ev, wo);
    seeds.push_back(file_bytes(tmp.string()));
    fs::remove(tmp);
  }
  const fs::path shared = fs::path(PREMAMBA_SOURCE_DIR) / ".." / "shared" / "data" / "real";
  if (fs::is_directory(shared))
    for (const auto& e : fs::directory_iterator(shared)) {
      const std::string ext = e.path().extension().string();
      const bool match = (fmt == "evt3" && ext == ".raw") || (fmt == "dat" && ext == ".dat") ||
                         (fmt == "aedat4" && ext == ".aedat4") || (fmt == "npy" && ext == ".npy");
      if (match && e.file_size() < (1u << 20)) seeds.push_back(file_bytes(e.path().string()));
    }
  return seeds;
}

void mutate(std::vector<uint8_t>& b, std::mt19937_64& rng,
            const std::vector<std::vector<uint8_t>>& seeds) {
  const int ops = 1 + int(rng() % 8);
  for (int k = 0; k < ops; ++k) {
    const size_t n = b.size();
    switch (rng() % 7) {
      case 0:
        if (n) b[rng() % n] ^= uint8_t(1u << (rng() % 8));
        break;
      case 1:
        if (n) b[rng() % n] = uint8_t(rng());
        break;
      case 2: b.insert(b.begin() + long(n ? rng() % n : 0), uint8_t(rng())); break;
      case 3:
        if (n) b.erase(b.begin() + long(rng() % n));
        break;
      case 4:
        if (n) b.resize(rng() % n);
        break;
      case 5:  // interesting values at a random place
        if (n >= 4) {
          static const uint32_t vals[] = {0, 0xFFFFFFFFu, 0x7FFFFFFFu, 0x80000000u, 1, 0xFFFF};
          const uint32_t v = vals[rng() % 6];
          std::memcpy(&b[rng() % (n - 3)], &v, 4);
        }
        break;
      case 6: {  // splice with another seed
        const auto& o = seeds[rng() % seeds.size()];
        if (!o.empty() && n) {
          const size_t at = rng() % n, from = rng() % o.size(),
                       len = std::min(o.size() - from, size_t(rng() % 64));
          b.insert(b.begin() + long(at), o.begin() + long(from), o.begin() + long(from + len));
        }
        break;
      }
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  double seconds = 5;
  std::string seed_dir;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--seconds")) seconds = std::atof(argv[i + 1]);
    if (!std::strcmp(argv[i], "--write-seeds")) seed_dir = argv[i + 1];
  }
  const auto seeds = make_seeds(PREMAMBA_FUZZ_FORMAT);
  if (!seed_dir.empty()) {
    std::filesystem::create_directories(seed_dir);
    for (size_t k = 0; k < seeds.size(); ++k) {
      std::ofstream f(seed_dir + "/seed" + std::to_string(k), std::ios::binary);
      f.write(reinterpret_cast<const char*>(seeds[k].data()), std::streamsize(seeds[k].size()));
    }
    std::printf("%zu seeds -> %s\n", seeds.size(), seed_dir.c_str());
    return 0;
  }
  std::mt19937_64 rng(12345);  // fixed: a failure reproduces
  const auto start = std::chrono::steady_clock::now();
  size_t runs = 0;
  for (const auto& s : seeds) LLVMFuzzerTestOneInput(s.data(), s.size()), ++runs;
  while (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() <
         seconds) {
    std::vector<uint8_t> b = seeds[rng() % seeds.size()];
    mutate(b, rng, seeds);
    LLVMFuzzerTestOneInput(b.data(), b.size());
    ++runs;
  }
  std::printf("fuzz %s: %zu inputs in %.1f s, no crash\n", PREMAMBA_FUZZ_FORMAT, runs, seconds);
  return 0;
}
