// The fast inference engine's kernels: plain functions over raw float rows, compiled once per
// instruction set (kernels_generic.cpp, kernels_avx2.cpp, kernels_avx512.cpp include
// kernels.inc with their own vector width) and chosen at run time (isa.cpp). No torch here:
// the drivers (mssm_fused.cpp, block_fused.cpp) own the tensors, the threads (at::parallel_for
// over tiles whose bounds do not depend on the thread count) and the validation.
//
// Layout conventions: every buffer is point-major [rows, channels] with the channel count
// padded to a multiple of the vector width W ("p" suffix: Dp, Cp, ...), padded lanes zero in
// the weights; strides are in elements.
#pragma once

#include <cstdint>
#include <utility>

namespace premamba::engine {

/// Prepared weights of one MS3M (`attn.mamba`) plus the block's norm1, padded and transposed
/// for the kernels (mssm_fused.cpp fills it from the LibTorch module).
struct MssmParams {
  int64_t C = 0, Cp = 0;            // model channels (true / padded)
  int64_t Di = 0, Dp = 0;           // inner channels 2C (true / padded)
  int64_t N = 0, R = 0;             // states, dt rank
  int64_t XPp = 0;                  // x_proj outputs R + 2N, padded
  static constexpr int K = 5;       // conv taps (d_conv), 'same' padding 2
  const float* norm1_w = nullptr;   // [C] block norm1 (null: the input is already normalised)
  const float* norm1_b = nullptr;   // [C]
  const float* ln_w = nullptr;      // [C] mamba.norm
  const float* ln_b = nullptr;      // [C]
  const float* w_in = nullptr;      // [C, 3Dp]  columns x | z | lx (in_proj rows, in_proj_single)
  const float* pad_x = nullptr;     // [Dp] x of a padded row: W_x beta (LN(0) = beta)
  const float* pad_lx = nullptr;    // [Dp] lx of a padded row: W_single beta
  const float* conv_w = nullptr;    // [K, Dp]   conv1d (depthwise) taps
  const float* conv_b = nullptr;    // [Dp]
  const float* single_w = nullptr;  // [K, Dp]   conv1d_single
  const float* single_b = nullptr;  // [Dp]
  const float* up_w = nullptr;    // [2, K, Dp] conv1d_single_adapt_up: outputs 2g, 2g+1 (read lx g)
  const float* up_b = nullptr;    // [2, Dp]
  const float* down_w = nullptr;  // [2, K, Dp] conv1d_single_adapt_down: output g reads 2g, 2g+1
  const float* down_b = nullptr;  // [Dp]
  const float* w_xproj = nullptr;  // [Dp, XPp] x_proj^T (dt | B | C)
  const float* w_dt = nullptr;     // [R, Dp]   dt_proj^T
  const float* b_dt = nullptr;     // [Dp]      dt_proj bias (the scan's delta_bias)
  const float* A = nullptr;        // [N, Dp]   -exp(A_log)^T
  const float* Dskip = nullptr;    // [Dp]
  const float* w_out = nullptr;    // [Dp, Cp]  out_proj^T
};

/// One block's MS3M sequences (see mssm.hpp MssmSequences) as the kernels read them.
/// Positions are serialized positions 0..n-1; batch element b owns [batch_begin[b],
/// batch_begin[b+1]) and is padded to L rows; window w's single sequence is
/// sptn[win_begin[w] .. win_begin[w+1]) (ascending positions), padded to BT_L rows.
struct MssmLayout {
  int64_t n = 0, B = 0, L = 0, BT = 0, BT_L = 0;
  const int64_t* order = nullptr;        // [n] position -> point row
  const int64_t* batch_begin = nullptr;  // [B + 1]
  const int64_t* sptn = nullptr;         // [n]
  const int64_t* win_begin = nullptr;    // [BT + 1]
};

/// Work buffers of one MS3M forward, by serialized position. Buffers may share storage with
/// one that is dead by then (mssm_fused.cpp: U over SF, DT over P's lx columns), hence the
/// strides.
constexpr int64_t kScanStates = 16;  // d_state of every MS3M (the only N ScanBwdRows runs)
constexpr int64_t kScanChunk = 16;   // steps the scan's backward recomputes from a checkpoint

struct MssmBuffers {
  float* P = nullptr;   // [n, 3Dp] x | z | lx
  float* SF = nullptr;  // [n, Dp] SiLU(conv1d_single(x)) of the single sequences
  float* LF = nullptr;  // [n, Dp] adapt_down(SiLU(adapt_up(lx)))
  float* U = nullptr;   // [n, Dp] u = SiLU(sigmoid(mc) * sf + mc) (the gate reads sf of its own
                        //          row only); the scan overwrites it with y * SiLU(z) + lf
  float* DT = nullptr;  // [n, ld_dt] softplus(dt_proj(x_dbl[:R]) + bias), Dp columns
  int64_t ld_dt = 0;    // row stride of DT, elements
  float* BC = nullptr;  // [n, 2N] B | C of every step
  // Training only (null in inference): the states before every kScanChunk-th step of each
  // sequence, [chunks, N, Dp] with sequence b's chunks from ckpt_begin[b], for the backward
  // (ScanBwdRowsTask::ckpt).
  float* ckpt = nullptr;
  const int64_t* ckpt_begin = nullptr;  // [B + 1]
};

/// Prepared STDF embedding (stdf.hpp), B = 1: Conv1d k3 pad 1 without bias everywhere.
struct StdfParams {
  int64_t C = 0, Cp = 0;            // output channels (16), padded
  const float* stem_w = nullptr;    // [3, 4, Cp] taps x input (x, y, t, p) x output
  const float* tn2_w = nullptr;     // [3, Cp]    tn_stem2 (1 -> C)
  float tn1_w[3] = {0, 0, 0};       // tn_stem1 (1 -> 1)
  float t_w[3] = {0, 0, 0};         // t_stem (1 -> 1)
  const float* final_w = nullptr;   // [3, C, Cp] stem_final conv
  const float* bn_scale = nullptr;  // [Cp] eval BatchNorm as scale and shift
  const float* bn_shift = nullptr;  // [Cp]
};

/// Dense rows: out[i, :Np] = bias + in[i, :K] W (W [K, Np], Np % W == 0), for i < m.
struct DenseArgs {
  const float* w;     // [K, Np]
  const float* bias;  // [Np] or null
  int64_t K, Np;
};

/// One channel of the selective scan's backward over one sequence (training:
/// ops/selective_scan_bwd_cpu.cpp drives it, selective_scan_bwd_ref is the definition). The N
/// states are the vector lanes, padded to Np (a multiple of W) with zeros in A, B and C, which
/// keeps a padded state, its adjoint and its gradients at zero.
struct ScanBwdRow {
  int64_t L = 0, Np = 0;
  const float* u = nullptr;      // [L]
  const float* delta = nullptr;  // [L] before bias and softplus
  const float* z = nullptr;      // [L] or null (no SiLU(z) gate)
  const float* dout = nullptr;   // [L]
  const float* A = nullptr;      // [Np]
  const float* B = nullptr;      // [L, Np]
  const float* C = nullptr;      // [L, Np]
  float bias = 0.f, skip = 0.f;  // delta_bias[d], D[d] (0 when absent)
  bool softplus = false;
  float* du = nullptr;         // [L] out
  float* ddelta = nullptr;     // [L] out (gradient of delta before bias and softplus)
  float* dz = nullptr;         // [L] out, when z
  float* dB = nullptr;         // [L, Np] accumulated (+=): sums over channels
  float* dC = nullptr;         // [L, Np] accumulated (+=)
  double* dA = nullptr;        // [Np] out (=), summed over steps in double
  double dD = 0, dbias = 0;    // out, summed over steps in double
  float* h = nullptr;          // work [L, Np] states
  float* a = nullptr;          // work [L, Np] exp(dt A)
  float* carry = nullptr;      // work [Np]
  float* dts = nullptr;        // work [L] dt
  float* ys = nullptr;         // work [L] y before the gate
  float* sig_delta = nullptr;  // work [L] sigmoid(delta + bias), when softplus
  float* sig_z = nullptr;      // work [L] sigmoid(z), when z
};

/// The selective scan's backward over point-major rows (training: ops/mssm_train_cpu.cpp drives
/// it, selective_scan_bwd_ref is the definition): rows [lo, hi) of one sequence, channels
/// [c0, c0 + W) as the vector lanes and the kScanStates states as independent chains, as the
/// forward's mssm_scan. The gate SiLU(z) and softplus(delta + bias) are always on (MS3M).
struct ScanBwdRows {
  int64_t ld = 0;                // row stride of u, delta, dout, du, ddelta, elements
  const float* u = nullptr;      // [n, ld]
  const float* delta = nullptr;  // [n, ld] before bias and softplus
  const float* dout = nullptr;   // [n, ld] gradient of y * SiLU(z)
  const float* z = nullptr;      // [n, ld_z]
  int64_t ld_z = 0;
  const float* BC = nullptr;  // [n, ld_bc]: B in [0, 16), C in [16, 32)
  int64_t ld_bc = 0;
  const float* A = nullptr;  // [16, ld_A] A transposed (channels contiguous)
  int64_t ld_A = 0;
  const float* bias = nullptr;  // [>= c0 + W] delta_bias
  const float* skip = nullptr;  // [>= c0 + W] D
  float* du = nullptr;          // [n, ld] out (=)
  float* ddelta = nullptr;      // [n, ld] out (=), gradient of delta before bias
  float* dz = nullptr;          // [n, ld_z] out (=)
};
/// Outputs of one (sequence, channel vector) task of ScanBwdRows, and its work space.
struct ScanBwdRowsTask {
  float* dBC = nullptr;     // [hi - lo, 32] out (=): dB | dC of each row, summed over the W lanes
  double* dA = nullptr;     // [16, W] out (=), summed over the rows in double
  double* dD = nullptr;     // [W] out (=)
  double* dbias = nullptr;  // [W] out (=)
  float* work = nullptr;    // scan_bwd_rows_work(hi - lo, W) floats
  // The forward's checkpoints of this sequence (MssmBuffers::ckpt, offset to its first chunk
  // and to c0), state q of chunk c at ckpt[(c * 16 + q) * ld_ckpt]; null: the kernel makes
  // them in its work space with one more forward pass.
  const float* ckpt = nullptr;
  int64_t ld_ckpt = 0;
};
inline int64_t scan_bwd_rows_work(int64_t len, int64_t width) {
  const int64_t chunks = (len + kScanChunk - 1) / kScanChunk;
  return (chunks + 2 * kScanChunk) * kScanStates * width + 2 * kScanChunk * width;
}

/// The single-window phase in training (ops/mssm_train_cpu.cpp; its definition is
/// ops/mssm_single_ref.cpp, the same loops in T):
///   sf = conv1d_single(x),  lf = adapt_down(SiLU(adapt_up(lx)))
/// over one window's sequence of ranks, the rows of rank q at position pos[q] of the point-major
/// arrays, q >= cnt the padded rows (pad_x, pad_lx), q outside [0, BT_L) the convolutions' zero
/// padding. Depthwise, K = 5 taps, 'same' padding 2; adapt_up gives 2 outputs per channel.
template <class T>
struct SinglePhaseT {
  int64_t Di = 0;                // channels (kernels: a multiple of W)
  const int64_t* pos = nullptr;  // [cnt] positions of the window's ranks
  int64_t cnt = 0, rows = 0;     // ranks; adapt_up rows (ranks and the 2 after, within BT_L)
  int64_t BT_L = 0;              // the padded single-sequence length
  const T* P = nullptr;          // [n, 3Di] x | z | lx
  const T* pad_x = nullptr;      // [Di]
  const T* pad_lx = nullptr;     // [Di]
  const T* single_t = nullptr;   // [K, Di] conv1d_single taps
  const T* single_b = nullptr;   // [Di]
  const T* up_t = nullptr;       // [2, K, Di] adapt_up taps (output 2d + e of channel d)
  const T* up_b = nullptr;       // [2, Di]
  const T* down_t = nullptr;     // [2, K, Di] adapt_down taps
  const T* down_b = nullptr;     // [Di]
  T* uppre = nullptr;            // [rows, 2, Di] adapt_up before SiLU, this window's rows
  T* upa = nullptr;              // [rows, 2, Di] after SiLU
  // Forward outputs (=), by position:
  T* sfpre = nullptr;  // [n, Di] conv1d_single(x) (before SiLU)
  T* lf = nullptr;     // [n, Di]
  // Backward:
  const T* dyl = nullptr;  // [n, Di] gradient of lf
  const T* dsf = nullptr;  // [n, Di] gradient of sfpre
  T* dup = nullptr;        // [rows, 2, Di] out (=): gradient of uppre
  T* dP = nullptr;         // [n, 3Di]: x columns +=, lx columns = (real ranks)
};
using SinglePhase = SinglePhaseT<float>;

struct KernelTable {
  const char* name;  // "avx512", "avx2", "generic"
  int width;         // floats per vector

  // MS3M, in phase order (mssm_fused.cpp):
  /// Positions [j0, j1): P[j] = LN(norm1(feat[order[j]])) W_in.
  void (*mssm_project)(const MssmParams&, const MssmLayout&, const float* feat, MssmBuffers&,
                       int64_t j0, int64_t j1);
  /// Ranks [r0, r1) of one window's single sequence: rows[i] ([r1 - r0 + 8]) is the x | z | lx
  /// row ([3Dp]) of rank r0 - 4 + i, as the driver resolves it (a real row, the padded row, or
  /// zeros for ranks outside [0, BT_L)); writes SF and LF ([*, Dp]) of rank r at row
  /// out_row[r - r0].
  void (*mssm_single)(const MssmParams&, const float* const* rows, int64_t r0, int64_t r1,
                      int64_t BT_L, const int64_t* out_row, float* SF, float* LF);
  /// Batch element b, positions [j0, j1) inside it: U, DT, BC.
  void (*mssm_gate)(const MssmParams&, const MssmLayout&, MssmBuffers&, int64_t b, int64_t j0,
                    int64_t j1);
  /// Batch element b, channels [c0, c0 + W): the selective scan over the whole sequence.
  void (*mssm_scan)(const MssmParams&, const MssmLayout&, MssmBuffers&, int64_t b, int64_t c0);
  /// Rows [j0, j1) of the buffers, channels [c0, c0 + W): the selective scan from the states
  /// in `state` ([N, Dp], read at c0), which it leaves holding the states after row j1 - 1 (the
  /// fused forward runs a sequence chunk by chunk).
  void (*mssm_scan_rows)(const MssmParams&, MssmBuffers&, int64_t j0, int64_t j1, int64_t c0,
                         float* state);
  /// Positions [j0, j1): out[order[j]] = resid[order[j]] + out_proj(U[j]) (resid may be null).
  void (*mssm_output)(const MssmParams&, const MssmLayout&, const MssmBuffers&, const float* resid,
                      float* out, int64_t j0, int64_t j1);

  // Block parts (block_fused.cpp), rows [i0, i1) of point-major [n, C] arrays:
  /// x = feat + LN(conv_out W + b) (cpe: Linear then LayerNorm, then the residual).
  void (*cpe_tail)(const float* conv_out, const float* feat, int64_t C, DenseArgs lin,
                   const float* ln_w, const float* ln_b, float* x, int64_t i0, int64_t i1);
  /// out = x + fc2(GELU(fc1(LN(x)))).
  void (*mlp)(const float* x, int64_t C, const float* ln_w, const float* ln_b, DenseArgs fc1,
              DenseArgs fc2, float* out, int64_t i0, int64_t i1);
  /// SubMConv3d rows [i0, i1): out[p] = bias + sum_tap W[tap] in[nbr[p][tap]], weights
  /// [27, Cin, Coutp], out [n, Cout].
  void (*sparse_conv)(const float* in, int64_t cin, const int32_t* nbr, const float* w,
                      const float* bias, int64_t cout, int64_t coutp, float* out, int64_t i0,
                      int64_t i1);
  /// STDF over positions [j0, j1) of the one sequence (feat [n, 5] point rows x, y, t, p, tn
  /// read in serialized order `order`); writes out[order[j]] ([n, C]).
  void (*stdf)(const StdfParams&, const int64_t* order, int64_t n, const float* feat, float* out,
               int64_t j0, int64_t j1);
  /// Plain dense rows (tests, heads): out[i, :N] = bias + in[i] W, stride ldo.
  void (*dense)(const float* in, int64_t ldi, DenseArgs d, float* out, int64_t ldo, int64_t N,
                int64_t i0, int64_t i1);
  /// Vector math checked against libm by the tests: y[i] = f(x[i]) for f in
  /// {0: exp, 1: sigmoid, 2: silu, 3: softplus (threshold 20), 4: gelu (erf form)}.
  void (*math)(int f, const float* x, float* y, int64_t n);

  // Training kernels:
  /// The selective scan's backward for one channel (ScanBwdRow).
  void (*scan_bwd_row)(ScanBwdRow&);
  /// The same over point-major rows [lo, hi), channels [c0, c0 + W) (ScanBwdRows).
  void (*scan_bwd_rows)(const ScanBwdRows&, int64_t lo, int64_t hi, int64_t c0,
                        const ScanBwdRowsTask&);
  /// A block of gathered pairs of the SubMConv3d weight gradient:
  /// tot[o, c] += double(sum_k G[k, o] X[k, c]) for k < m, the inner sum in float32 in k order;
  /// G [m, Coutq] (Coutq % 4 == 0), X [m, Cinp] (Cinp % W == 0), tot [Coutq, Cinp].
  void (*outer_accumulate)(const float* G, int64_t coutq, const float* X, int64_t cinp, int64_t m,
                           double* tot);
  /// SinglePhase forward, adapt_up rows [r0, r1): uppre and upa.
  void (*single_fwd_up)(const SinglePhase&, int64_t r0, int64_t r1);
  /// SinglePhase forward, output ranks [r0, r1): sfpre and lf (reads upa).
  void (*single_fwd_out)(const SinglePhase&, int64_t r0, int64_t r1);
  /// SinglePhase backward, adapt_up rows [r0, r1): dup, and += the up taps' [2, K, Di] and bias'
  /// [2, Di] gradients.
  void (*single_bwd_up)(const SinglePhase&, int64_t r0, int64_t r1, float* d_up_t, float* d_up_b);
  /// SinglePhase backward, input ranks [q0, q1) (q1 up to BT_L): dP's x (+=) and lx (=) columns;
  /// ranks
  /// >= cnt add into d_pad_x, d_pad_lx [Di].
  void (*single_bwd_input)(const SinglePhase&, int64_t q0, int64_t q1, float* d_pad_x,
                           float* d_pad_lx);
  /// SinglePhase backward, output ranks [r0, r1): += the conv1d_single taps' [K, Di] and bias' [Di]
  /// and the adapt_down taps' [2, K, Di] and bias' [Di] gradients.
  void (*single_bwd_weights)(const SinglePhase&, int64_t r0, int64_t r1, float* d_single_t,
                             float* d_single_b, float* d_down_t, float* d_down_b);
};

extern const KernelTable kernels_generic;
extern const KernelTable kernels_avx2;    // width 8, needs AVX2 + FMA
extern const KernelTable kernels_avx512;  // width 16, needs AVX-512 F/DQ/BW/VL

/// The widest table this CPU runs (detected once), unless PREMAMBA_SIMD=generic|avx2|avx512
/// asks for a narrower one. Tables the CPU cannot run are never returned.
const KernelTable& kernels();
/// Every table this CPU can run, widest first (tests compare them all with the reference).
const KernelTable* const* available_kernels(int* count);

inline int64_t round_up(int64_t x, int64_t m) {
  return (x + m - 1) / m * m;
}

}  // namespace premamba::engine
