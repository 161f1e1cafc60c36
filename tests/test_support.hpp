// Helpers shared by the tests: paths to ../shared data, temporary directories, generated events.
#pragma once

#include <gtest/gtest.h>
#include <sys/wait.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

#include "engine/kernels.hpp"
#include "premamba/error.hpp"
#include "premamba/events.hpp"
#include "premamba/io.hpp"

namespace premamba::testing {

inline std::string source_dir() {
  return PREMAMBA_SOURCE_DIR;
}
/// Every kernel table this CPU runs, widest first (tests compare each with the reference).
inline std::vector<const engine::KernelTable*> kernel_tables() {
  int n = 0;
  const engine::KernelTable* const* t = engine::available_kernels(&n);
  return std::vector<const engine::KernelTable*>(t, t + n);
}

/// ../shared next to the checkout (read-only data: recordings, golden, weights).
inline std::string shared_dir() {
  if (const char* d = std::getenv("PREMAMBA_SHARED_DIR")) return d;
  return source_dir() + "/../shared";
}
inline std::string real_data(const std::string& name) {
  return shared_dir() + "/data/real/" + name;
}

/// The premamba program run as a user runs it: exit code and stdout + stderr.
struct CmdResult {
  int code;
  std::string out;
};
/// Runs a /bin/sh command line; its exit status and what it printed on stdout.
inline CmdResult run_command(const std::string& cmd) {
  std::FILE* p = ::popen(cmd.c_str(), "r");
  std::string out;
  std::array<char, 4096> buf;
  size_t n;
  while ((n = std::fread(buf.data(), 1, buf.size(), p)) > 0) out.append(buf.data(), n);
  const int st = ::pclose(p);
  return {WIFEXITED(st) ? WEXITSTATUS(st) : -1, out};
}
inline CmdResult run_cli(const std::string& args) {
  return run_command(std::string(PREMAMBA_CLI) + " " + args + " 2>&1");
}

inline std::vector<uint8_t> file_bytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(f), {}};
}
inline std::string file_text(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(f), {}};
}
inline void put_bytes(const std::string& path, const std::vector<uint8_t>& b) {
  std::ofstream f(path, std::ios::binary);
  f.write(reinterpret_cast<const char*>(b.data()), std::streamsize(b.size()));
}
inline void put_text(const std::string& path, const std::string& s) {
  std::ofstream(path, std::ios::binary) << s;
}

/// The message of the FormatError that reading `path` throws, or "" if it reads.
inline std::string read_error(const std::string& path, const ReadOptions& o = {}) {
  try {
    read_events(path, o);
  } catch (const FormatError& e) {
    return e.what();
  }
  return "";
}

/// A fresh empty directory under the build's temp area, removed at destruction.
class TempDir {
 public:
  TempDir() {
    static int counter = 0;
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    std::string name = std::string("premamba-") + (info ? info->test_suite_name() : "t") + "-" +
                       (info ? info->name() : "x") + "-" + std::to_string(::getpid()) + "-" +
                       std::to_string(counter++);
    path_ = std::filesystem::temp_directory_path() / name;
    std::filesystem::remove_all(path_);
    std::filesystem::create_directories(path_);
  }
  ~TempDir() { std::filesystem::remove_all(path_); }
  std::string file(const std::string& name) const { return (path_ / name).string(); }
  const std::filesystem::path& path() const { return path_; }

 private:
  std::filesystem::path path_;
};

/// Random time-ordered events on a width x height sensor (deterministic for a seed), with
/// bursts of equal timestamps and neighbouring x (to exercise vector encodings).
inline EventBuffer random_events(size_t n, int width, int height, uint64_t seed,
                                 bool labels = false) {
  std::mt19937_64 rng(seed);
  EventBuffer ev;
  ev.geometry = {width, height};
  int64_t t = 1000 + int64_t(rng() % 5000);
  while (ev.size() < n) {
    t += int64_t(rng() % 50);
    const uint16_t y = uint16_t(rng() % height);
    uint16_t x = uint16_t(rng() % width);
    const uint8_t p = uint8_t(rng() & 1);
    const int burst = 1 + int(rng() % 6);
    for (int k = 0; k < burst && ev.size() < n; ++k) {
      ev.push_back(x, y, t, p);
      if (labels) ev.label.push_back(int8_t(rng() % 3) - 1);
      x = uint16_t((x + 1 + rng() % 3) % width);
    }
  }
  return ev;
}

inline void expect_same_events(const EventBuffer& a, const EventBuffer& b, bool labels = false) {
  ASSERT_EQ(a.size(), b.size());
  for (size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a.t[i], b.t[i]) << "event " << i;
    ASSERT_EQ(a.x[i], b.x[i]) << "event " << i;
    ASSERT_EQ(a.y[i], b.y[i]) << "event " << i;
    ASSERT_EQ(a.p[i], b.p[i]) << "event " << i;
    if (labels) {
      ASSERT_EQ(a.label[i], b.label[i]) << "event " << i;
    }
  }
}

}  // namespace premamba::testing
