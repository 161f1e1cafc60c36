// The fused MS3M's single-window phase in training, forward and backward in plain loops (the
// definition; the kernels are engine::KernelTable::single_*, ops/mssm_train_cpu.cpp drives
// both). Instantiated for float and double; see engine::SinglePhaseT for the arrays.
#pragma once

#include <cstdint>

#include "engine/kernels.hpp"

namespace premamba::ops {

template <class T>
void single_fwd_up_ref(const engine::SinglePhaseT<T>& a, int64_t r0, int64_t r1);
template <class T>
void single_fwd_out_ref(const engine::SinglePhaseT<T>& a, int64_t r0, int64_t r1);
template <class T>
void single_bwd_up_ref(const engine::SinglePhaseT<T>& a, int64_t r0, int64_t r1, T* d_up_t,
                       T* d_up_b);
template <class T>
void single_bwd_input_ref(const engine::SinglePhaseT<T>& a, int64_t q0, int64_t q1, T* d_pad_x,
                          T* d_pad_lx);
template <class T>
void single_bwd_weights_ref(const engine::SinglePhaseT<T>& a, int64_t r0, int64_t r1, T* d_single_t,
                            T* d_single_b, T* d_down_t, T* d_down_b);

}  // namespace premamba::ops
