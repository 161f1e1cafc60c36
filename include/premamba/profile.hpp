// Per-op wall time, FLOPs and bytes while an OpProfile is active (premamba derain --profile and
// the benchmarks print it as a roofline table). Ops open an `OpTimer` around their work on the
// calling thread (never inside parallel bodies); nothing is recorded when no profile is active.
// An op's FLOPs are what it adds to the active FlopCount (premamba/flops.hpp) meanwhile, so a
// profile is only complete under a FlopScope; its bytes are the caller's estimate of the memory
// it reads and writes once. One forward at a time, as StageProfile and FlopScope.
#pragma once

#include <chrono>
#include <map>
#include <string>

#include "premamba/flops.hpp"

namespace premamba {

struct OpStats {
  double seconds = 0, flops = 0, bytes = 0;
  int64_t calls = 0;
};

class OpProfile {
 public:
  std::map<std::string, OpStats> ops;  // by name, e.g. "mssm.scan"
  void clear() { ops.clear(); }
};

/// The profile ops record into, or null.
OpProfile* active_op_profile();

/// Records into `sink` for its lifetime (nesting restores the outer one).
class OpProfileScope {
 public:
  explicit OpProfileScope(OpProfile& sink);
  ~OpProfileScope();
  OpProfileScope(const OpProfileScope&) = delete;
  OpProfileScope& operator=(const OpProfileScope&) = delete;

 private:
  OpProfile* previous_;
};

/// Adds its scope's wall time, the FLOPs counted meanwhile and `bytes` to op `name`.
class OpTimer {
 public:
  OpTimer(const char* name, double bytes) : name_(name), bytes_(bytes) {
    if (active_op_profile()) {
      flops0_ = active_flop_count() ? active_flop_count()->total() : 0;
      start_ = std::chrono::steady_clock::now();
    }
  }
  ~OpTimer();
  OpTimer(const OpTimer&) = delete;
  OpTimer& operator=(const OpTimer&) = delete;

 private:
  const char* name_;
  double bytes_, flops0_ = 0;
  std::chrono::steady_clock::time_point start_;
};

/// Wall time per stage kind, accumulated while `enabled` (premamba derain --profile and the
/// benchmarks report it). Not thread-safe: one model forward at a time.
struct StageProfile {
  bool enabled = false;
  double voxelize = 0, serialize = 0, kernel_map = 0, stdf = 0, cpe = 0, mssm = 0, mlp = 0,
         pool = 0, unpool = 0, head = 0;
  double block = 0;  // whole blocks run by the fast engine (cpe + MS3M + MLP fused)
  double total() const {
    return voxelize + serialize + kernel_map + stdf + cpe + mssm + mlp + pool + unpool + head +
           block;
  }
};
StageProfile& stage_profile();

/// Adds the wall time of its scope to one StageProfile field when profiling is on.
class StageTimer {
 public:
  explicit StageTimer(double StageProfile::*field);
  ~StageTimer();
  StageTimer(const StageTimer&) = delete;
  StageTimer& operator=(const StageTimer&) = delete;

 private:
  double StageProfile::*field_;
  std::chrono::steady_clock::time_point start_;
};

}  // namespace premamba
