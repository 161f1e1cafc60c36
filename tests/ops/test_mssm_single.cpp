// The single-window phase's training kernels (engine::KernelTable::single_*) against their
// definition (ops/mssm_single_ref.cpp) on every instruction set this CPU runs: windows shorter
// than the taps' reach, a window with padded ranks up to BT_L, ranks scattered over the
// positions, and tasks that start inside a window. The definition itself is checked against
// LibTorch autograd and finite differences through the fused MS3M (test_mssm_train.cpp).
// Breaks they catch: a tap read at the wrong rank offset (r + k - 2 against r - k + 2), the
// padded rows taken as zero (or the zero padding as the padded row), the lx gradient added to
// instead of set for real ranks, a weight-gradient register not added back to the partial.
#include <gtest/gtest.h>

#include <algorithm>
#include <numeric>
#include <random>
#include <vector>

#include "engine/kernels.hpp"
#include "ops/mssm_single_ref.hpp"
#include "test_support.hpp"

namespace {

using premamba::engine::SinglePhase;

struct Window {
  int64_t cnt, BT_L;
};

struct Arrays {
  int64_t n, Di;
  std::vector<int64_t> pos;
  std::vector<float> P, pad_x, pad_lx, single_t, single_b, up_t, up_b, down_t, down_b, dyl, dsf;
  Arrays(int64_t n_, int64_t Di_, int64_t cnt, uint64_t seed) : n(n_), Di(Di_) {
    std::mt19937_64 rng(seed);
    std::normal_distribution<float> nd(0.f, 1.f);
    const auto fill = [&](std::vector<float>& v, size_t size) {
      v.resize(size);
      for (float& x : v) x = nd(rng);
    };
    fill(P, size_t(n * 3 * Di));
    fill(pad_x, size_t(Di));
    fill(pad_lx, size_t(Di));
    fill(single_t, size_t(5 * Di));
    fill(single_b, size_t(Di));
    fill(up_t, size_t(10 * Di));
    fill(up_b, size_t(2 * Di));
    fill(down_t, size_t(10 * Di));
    fill(down_b, size_t(Di));
    fill(dyl, size_t(n * Di));
    fill(dsf, size_t(n * Di));
    // The window's ranks at increasing, scattered positions.
    std::vector<int64_t> all(static_cast<size_t>(n));
    std::iota(all.begin(), all.end(), 0);
    std::shuffle(all.begin(), all.end(), rng);
    pos.assign(all.begin(), all.begin() + cnt);
    std::sort(pos.begin(), pos.end());
  }
};

struct Out {
  std::vector<float> uppre, upa, sfpre, lf, dup, dP, grads;
};

// One window's forward and backward through `kt` (null: the definition), ranks in tasks of
// `tile` as the driver cuts them.
Out run(const Arrays& A, const Window& win, const premamba::engine::KernelTable* kt, int64_t tile) {
  const int64_t Di = A.Di, cnt = win.cnt;
  const int64_t rows = cnt == 0 ? 0 : std::min(cnt + 2, win.BT_L);
  Out o;
  o.uppre.assign(size_t(rows * 2 * Di), 0.f);
  o.upa.assign(size_t(rows * 2 * Di), 0.f);
  o.sfpre.assign(size_t(A.n * Di), 0.f);
  o.lf.assign(size_t(A.n * Di), 0.f);
  o.dup.assign(size_t(rows * 2 * Di), 0.f);
  o.dP.assign(size_t(A.n * 3 * Di), 0.5f);  // x columns: the multi path's gradient, added to
  // single taps | single bias | down taps | down bias | up taps | up bias | d pad_x | d pad_lx
  o.grads.assign(size_t(31 * Di), 0.f);
  float* g = o.grads.data();
  float *g_st = g, *g_sb = g + 5 * Di, *g_dt = g_sb + Di, *g_db = g_dt + 10 * Di, *g_ut = g_db + Di,
        *g_ub = g_ut + 10 * Di, *g_px = g_ub + 2 * Di, *g_pl = g_px + Di;
  SinglePhase a;
  a.Di = Di;
  a.pos = A.pos.data();
  a.cnt = cnt;
  a.rows = rows;
  a.BT_L = win.BT_L;
  a.P = A.P.data();
  a.pad_x = A.pad_x.data();
  a.pad_lx = A.pad_lx.data();
  a.single_t = A.single_t.data();
  a.single_b = A.single_b.data();
  a.up_t = A.up_t.data();
  a.up_b = A.up_b.data();
  a.down_t = A.down_t.data();
  a.down_b = A.down_b.data();
  a.uppre = o.uppre.data();
  a.upa = o.upa.data();
  a.sfpre = o.sfpre.data();
  a.lf = o.lf.data();
  a.dyl = A.dyl.data();
  a.dsf = A.dsf.data();
  a.dup = o.dup.data();
  a.dP = o.dP.data();
  using namespace premamba::ops;
  for (int64_t r0 = 0; r0 < rows; r0 += tile) {
    const int64_t r1 = std::min(rows, r0 + tile);
    kt ? kt->single_fwd_up(a, r0, r1) : single_fwd_up_ref(a, r0, r1);
  }
  for (int64_t r0 = 0; r0 < cnt; r0 += tile) {
    const int64_t r1 = std::min(cnt, r0 + tile);
    kt ? kt->single_fwd_out(a, r0, r1) : single_fwd_out_ref(a, r0, r1);
  }
  for (int64_t r0 = 0; r0 < rows; r0 += tile) {
    const int64_t r1 = std::min(rows, r0 + tile);
    kt ? kt->single_bwd_up(a, r0, r1, g_ut, g_ub) : single_bwd_up_ref(a, r0, r1, g_ut, g_ub);
  }
  for (int64_t r0 = 0; r0 < cnt; r0 += tile) {
    const int64_t r1 = std::min(cnt, r0 + tile);
    const int64_t q1 = r1 < cnt ? r1 : std::min(rows + 2, win.BT_L);
    if (kt) {
      kt->single_bwd_input(a, r0, q1, g_px, g_pl);
      kt->single_bwd_weights(a, r0, r1, g_st, g_sb, g_dt, g_db);
    } else {
      single_bwd_input_ref(a, r0, q1, g_px, g_pl);
      single_bwd_weights_ref(a, r0, r1, g_st, g_sb, g_dt, g_db);
    }
  }
  return o;
}

void expect_near(const std::vector<float>& got, const std::vector<float>& want,
                 const std::string& what) {
  ASSERT_EQ(got.size(), want.size()) << what;
  double err = 0, norm = 0;
  for (size_t i = 0; i < got.size(); ++i) {
    err = std::max(err, double(std::abs(got[i] - want[i])));
    norm = std::max(norm, double(std::abs(want[i])));
  }
  EXPECT_LE(err, 1e-5 * std::max(1.0, norm)) << what;
}

TEST(MssmSingle, KernelsMatchTheDefinition) {
  // cnt, BT_L: a window shorter than the taps, one equal to BT_L, one with padded ranks after
  // it, an empty one; tiles of 3 ranks put task edges inside windows.
  const Window windows[] = {{2, 2}, {7, 7}, {11, 19}, {40, 43}, {0, 9}};
  for (const premamba::engine::KernelTable* kt : premamba::testing::kernel_tables())
    for (int64_t Di : {int64_t(kt->width), int64_t(2 * kt->width), int64_t(32)})
      for (const Window& w : windows)
        for (int64_t tile : {int64_t(3), int64_t(128)}) {
          if (Di % kt->width) continue;
          const Arrays A(60, Di, w.cnt, uint64_t(Di * 100 + w.cnt));
          const Out want = run(A, w, nullptr, tile), got = run(A, w, kt, tile);
          const std::string what = std::string(kt->name) + " Di " + std::to_string(Di) + " cnt " +
                                   std::to_string(w.cnt) + " BT_L " + std::to_string(w.BT_L) +
                                   " tile " + std::to_string(tile);
          expect_near(got.uppre, want.uppre, what + ": uppre");
          expect_near(got.upa, want.upa, what + ": upa");
          expect_near(got.sfpre, want.sfpre, what + ": sfpre");
          expect_near(got.lf, want.lf, what + ": lf");
          expect_near(got.dup, want.dup, what + ": dup");
          expect_near(got.dP, want.dP, what + ": dP");
          expect_near(got.grads, want.grads, what + ": weight and pad gradients");
        }
}

}  // namespace
