#include "premamba/flops.hpp"

namespace premamba {

namespace {
FlopCount* g_active = nullptr;  // one forward at a time (see flops.hpp)
}

FlopCount& FlopCount::operator+=(const FlopCount& o) {
  linear += o.linear;
  conv1d += o.conv1d;
  sparse_conv += o.sparse_conv;
  scan += o.scan;
  norm += o.norm;
  elementwise += o.elementwise;
  macs += o.macs;
  dense_macs += o.dense_macs;
  return *this;
}

FlopCount* active_flop_count() {
  return g_active;
}

FlopScope::FlopScope(FlopCount& sink) : previous_(g_active) {
  g_active = &sink;
}
FlopScope::~FlopScope() {
  g_active = previous_;
}

namespace flops {

void linear(double rows, double in, double out, bool bias) {
  if (!g_active) return;
  const double macs = rows * in * out;
  g_active->macs += macs;
  g_active->dense_macs += macs;
  g_active->linear += 2 * macs + (bias ? rows * out : 0);
}

void conv1d(double batch, double length, double in, double out, double k, double groups,
            bool bias) {
  if (!g_active) return;
  const double macs = batch * length * out * (in / groups) * k;
  g_active->macs += macs;
  g_active->dense_macs += macs;
  g_active->conv1d += 2 * macs + (bias ? batch * length * out : 0);
}

void sparse_conv(double pairs, double rows, double in, double out, bool bias) {
  if (!g_active) return;
  const double macs = pairs * in * out;
  g_active->macs += macs;
  g_active->sparse_conv += 2 * macs + (bias ? rows * out : 0);
}

void selective_scan(double Bt, double D, double L, double N, bool gate, bool skip) {
  if (!g_active) return;
  const double steps = Bt * D * L;
  g_active->macs += steps * N * 2;  // the state update and the C h read-out
  g_active->scan += steps * (7 * N + 2 + (skip ? 2 : 0) + (gate ? 2 : 0));
}

void layer_norm(double numel) {
  if (g_active) g_active->norm += 5 * numel;
}
void batch_norm(double numel) {
  if (g_active) g_active->norm += 2 * numel;
}
void elementwise(double numel, double per_element) {
  if (g_active) g_active->elementwise += numel * per_element;
}

}  // namespace flops
}  // namespace premamba
