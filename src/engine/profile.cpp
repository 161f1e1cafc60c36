#include "premamba/profile.hpp"

namespace premamba {

namespace {
OpProfile*& active() {
  static OpProfile* p = nullptr;
  return p;
}
}  // namespace

OpProfile* active_op_profile() {
  return active();
}

OpProfileScope::OpProfileScope(OpProfile& sink) : previous_(active()) {
  active() = &sink;
}
OpProfileScope::~OpProfileScope() {
  active() = previous_;
}

OpTimer::~OpTimer() {
  OpProfile* p = active();
  if (!p) return;
  OpStats& s = p->ops[name_];
  s.seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  s.flops += (active_flop_count() ? active_flop_count()->total() : 0) - flops0_;
  s.bytes += bytes_;
  ++s.calls;
}

StageProfile& stage_profile() {
  static StageProfile p;
  return p;
}

StageTimer::StageTimer(double StageProfile::*field) : field_(field) {
  if (stage_profile().enabled) start_ = std::chrono::steady_clock::now();
}

StageTimer::~StageTimer() {
  if (stage_profile().enabled)
    stage_profile().*field_ +=
        std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

}  // namespace premamba
