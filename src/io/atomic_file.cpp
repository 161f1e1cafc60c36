// Temporary-and-rename output (atomic_file.hpp).
#include "premamba/atomic_file.hpp"

#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>

#include "premamba/error.hpp"

namespace premamba {

namespace {

// The temporaries in progress, readable from a signal handler: slots hold heap copies of the
// names (nullptr: free), claimed and released with atomic exchanges, never freed while
// registered.
constexpr size_t kSlots = 256;
std::atomic<char*> g_temporaries[kSlots];

void register_temporary(const std::string& temp) {
  char* copy = ::strdup(temp.c_str());
  if (!copy) return;
  for (auto& slot : g_temporaries) {
    char* expected = nullptr;
    if (slot.compare_exchange_strong(expected, copy)) return;
  }
  std::free(copy);  // full: this one is not covered by the handler
}

void unregister_temporary(const std::string& temp) {
  for (auto& slot : g_temporaries) {
    char* p = slot.load();
    if (p && temp == p && slot.compare_exchange_strong(p, nullptr)) {
      std::free(p);
      return;
    }
  }
}

extern "C" void remove_temporaries_and_die(int sig) {
  for (auto& slot : g_temporaries)
    if (const char* p = slot.load()) ::unlink(p);  // async-signal-safe
  std::signal(sig, SIG_DFL);
  std::raise(sig);
}

}  // namespace

std::string temporary_path_for(const std::string& path) {
  std::random_device rd;
  std::string temp =
      path + ".tmp-" + std::to_string(::getpid()) + "-" + std::to_string(rd() & 0xffffff);
  register_temporary(temp);
  return temp;
}

void move_into_place(const std::string& temp, const std::string& path) {
  if (std::rename(temp.c_str(), path.c_str()) != 0) {
    const int e = errno;
    discard_temporary(temp);
    throw IoError(path + ": cannot move the finished output into place: " + std::strerror(e));
  }
  unregister_temporary(temp);
}

void discard_temporary(const std::string& temp) {
  std::remove(temp.c_str());
  unregister_temporary(temp);
}

void forget_temporary(const std::string& temp) {
  unregister_temporary(temp);
}

void install_signal_cleanup() {
  static const bool installed = [] {
    for (const int sig : {SIGINT, SIGTERM, SIGHUP, SIGPIPE}) {
      struct sigaction sa {};
      sa.sa_handler = remove_temporaries_and_die;
      sigemptyset(&sa.sa_mask);
      sigaction(sig, &sa, nullptr);
    }
    return true;
  }();
  (void)installed;
}

void write_file_atomically(const std::string& path, const std::string& content) {
  const std::string temp = temporary_path_for(path);
  std::FILE* f = std::fopen(temp.c_str(), "wb");
  if (!f) {
    const int e = errno;
    unregister_temporary(temp);
    throw IoError(path + ": cannot create output file: " + std::strerror(e));
  }
  const bool written = std::fwrite(content.data(), 1, content.size(), f) == content.size();
  const int e = errno;
  if (std::fclose(f) != 0 || !written) {
    discard_temporary(temp);
    throw IoError(path + ": write failed: " + std::strerror(written ? errno : e));
  }
  move_into_place(temp, path);
}

}  // namespace premamba
