// PRE-Mamba's network on the engine's kernels (network.hpp), B = 1. What it computes and in
// which order follows the LibTorch modules (src/model/pre_mamba.cpp, PRE_Mamba.py): the fast
// path of every Block, STDF's fused form, and the pooling / unpooling / head on dense kernels.
#include "premamba/network.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "engine/fused.hpp"
#include "engine/parallel.hpp"
#include "premamba/flops.hpp"
#include "premamba/model_file.hpp"
#include "premamba/profile.hpp"

namespace premamba::runtime {

namespace {

using engine::DenseArgs;
using engine::KernelTable;
using engine::PackedStore;
using engine::PrefixedWeights;
using engine::WeightSource;

/// A Linear layer packed for the dense kernel.
struct Dense {
  PackedStore store;
  DenseArgs args{};
  int64_t out = 0;
  Dense(const WeightSource& w, const std::string& name, const KernelTable& kt) {
    size_t hw, hb;
    args = engine::pack_linear(store, w, name, kt.width, &hw, &hb);
    args.w = store.at(hw);
    args.bias = store.at(hb);
    out = w.get_rank(name + ".weight", 2).shape[0];
  }
  /// out[i, :this->out] for in [m, args.K] rows (strides in elements).
  void apply(const KernelTable& kt, const float* in, int64_t ldi, int64_t m, float* y,
             int64_t ldo) const {
    flops::linear(double(m), double(args.K), double(out), true);
    engine::parallel_for(0, m, 256,
                         [&](int64_t b, int64_t e) { kt.dense(in, ldi, args, y, ldo, out, b, e); });
  }
};

/// Eval BatchNorm1d as scale and shift (pooling and unpooling: eps 1e-3, PRE_Mamba.py).
struct BatchNorm {
  std::vector<float> scale, shift;
  BatchNorm(const WeightSource& w, const std::string& name, int64_t C, double eps = 1e-3) {
    const float* mean = w.get(name + ".running_mean", {C}).data;
    const float* var = w.get(name + ".running_var", {C}).data;
    const float* gamma = w.get(name + ".weight", {C}).data;
    const float* beta = w.get(name + ".bias", {C}).data;
    scale.resize(size_t(C));
    shift.resize(size_t(C));
    for (int64_t c = 0; c < C; ++c) {
      const double s = double(gamma[c]) / std::sqrt(double(var[c]) + eps);
      scale[size_t(c)] = float(s);
      shift[size_t(c)] = float(double(beta[c]) - double(mean[c]) * s);
    }
  }
  /// x [m, C] <- GELU(x * scale + shift), in place.
  void apply_gelu(const KernelTable& kt, float* x, int64_t m) const {
    const int64_t C = int64_t(scale.size());
    flops::batch_norm(double(m * C));
    flops::elementwise(double(m * C));  // GELU
    engine::parallel_for(0, m, 256, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i)
        for (int64_t c = 0; c < C; ++c)
          x[i * C + c] = x[i * C + c] * scale[size_t(c)] + shift[size_t(c)];
      kt.math(4, x + b * C, x + b * C, (e - b) * C);
    });
  }
};

/// The points of one stage: geometry, serialization, kernel map and MS3M layouts.
struct Stage {
  int64_t n = 0;
  std::vector<int64_t> grid, tn;     // [n, 3], [n]
  std::vector<int64_t> code, order;  // [4, n] each
  std::vector<int32_t> nbr;          // [n, 27]
  int64_t pairs = 0;
  std::array<geometry::WindowLayout, 4> layouts;
  std::array<bool, 4> have_layout{};

  void sort_rows() {
    order.resize(code.size());
    engine::parallel_for(0, 4, 1, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r)
        geometry::sort_codes(code.data() + r * n, n, order.data() + r * n, nullptr);
    });
  }
  void build_kernel_map() {
    nbr.resize(size_t(n) * 27);
    const std::array<int64_t, 27> counts =
        geometry::kernel_neighbours(nullptr, grid.data(), n, nbr.data());
    pairs = 0;
    for (int64_t c : counts) pairs += c;
  }
  engine::MssmLayout layout(int64_t k, int64_t windows) {
    geometry::WindowLayout& l = layouts[size_t(k)];
    if (!have_layout[size_t(k)]) {
      l = geometry::window_layout(order.data() + k * n, tn.data(), n, windows);
      have_layout[size_t(k)] = true;
    }
    return engine::MssmLayout{l.n,
                              l.B(),
                              l.L,
                              l.BT,
                              l.BT_L,
                              l.order,
                              l.batch_begin.data(),
                              l.sptn.data(),
                              l.window_begin.data()};
  }
};

}  // namespace

struct Network::Impl {
  const KernelTable* kt;
  int windows;
  std::shared_ptr<engine::PreparedStdf> stdf;
  std::vector<std::shared_ptr<engine::PreparedBlock>> enc0, enc1, dec0;
  Dense pool_proj, unpool_proj, unpool_skip, head;
  BatchNorm pool_norm, unpool_norm, skip_norm;

  Impl(const WeightSource& w, const KernelTable& k, int win)
      : kt(&k),
        windows(win),
        pool_proj(w, "backbone.enc.enc1.down.proj", k),
        unpool_proj(w, "backbone.dec.dec0.up.proj.0", k),
        unpool_skip(w, "backbone.dec.dec0.up.proj_skip.0", k),
        head(w, "seg_head.0", k),
        pool_norm(w, "backbone.enc.enc1.down.norm.0", pool_proj.out),
        unpool_norm(w, "backbone.dec.dec0.up.proj.1", unpool_proj.out),
        skip_norm(w, "backbone.dec.dec0.up.proj_skip.1", unpool_skip.out) {
    if (windows < 1) throw std::invalid_argument("Network: windows must be >= 1");
    stdf = engine::prepare_stdf(PrefixedWeights(w, "backbone.embedding."), k);
    const auto blocks = [&](const std::string& prefix, int count) {
      std::vector<std::shared_ptr<engine::PreparedBlock>> out;
      for (int i = 0; i < count; ++i)
        out.push_back(engine::prepare_block(
            PrefixedWeights(w, prefix + "block" + std::to_string(i) + "."), k));
      return out;
    };
    enc0 = blocks("backbone.enc.enc0.", 2);
    enc1 = blocks("backbone.enc.enc1.", 4);
    dec0 = blocks("backbone.dec.dec0.", 2);
  }

  /// Runs `blocks` on the stage; feat [n, C] in and out (ping-pong with `spare`); sparse is the
  /// first block's sparse-conv input (the later ones read the previous block's output).
  void run_blocks(const std::vector<std::shared_ptr<engine::PreparedBlock>>& blocks, Stage& st,
                  std::vector<float>& feat, const std::vector<float>* sparse,
                  std::vector<float>& spare) const {
    const engine::KernelMapView kmap{st.n, st.nbr.data(), st.pairs};
    for (size_t i = 0; i < blocks.size(); ++i) {
      const int64_t k = int64_t(i) % 4;  // Block(c, i): order_index i over four orders
      StageTimer timer(&StageProfile::block);
      spare.resize(feat.size());
      const float* sp = i == 0 && sparse ? sparse->data() : feat.data();
      engine::block_forward(*kt, *blocks[i], feat.data(), sp, kmap, st.layout(k, windows),
                            spare.data());
      feat.swap(spare);
    }
  }
};

Network::Network(const WeightSource& w, int windows) : Network(w, engine::kernels(), windows) {}
Network::Network(const WeightSource& w, const KernelTable& kt, int windows)
    : impl_(std::make_unique<Impl>(w, kt, windows)) {}
Network::~Network() = default;
Network::Network(Network&&) noexcept = default;
Network& Network::operator=(Network&&) noexcept = default;
int Network::windows() const {
  return impl_->windows;
}

std::vector<float> Network::forward(const NetworkInput& in, OrderPermutation& perm) const {
  const Impl& m = *impl_;
  const KernelTable& kt = *m.kt;
  const int64_t n = in.n;
  std::vector<float> logits(size_t(n) * 2);
  if (n == 0) return logits;
  if (n > std::numeric_limits<int32_t>::max())  // the kernel map's rows are int32
    throw std::invalid_argument("Network: " + std::to_string(n) + " points (at most 2^31 - 1)");
  // Stage 0: serialization (structure.py:61-117; batch bits 0).
  Stage s0;
  s0.n = n;
  s0.grid.assign(in.grid, in.grid + 3 * n);
  s0.tn.assign(in.tn, in.tn + n);
  {
    StageTimer st(&StageProfile::serialize);
    OpTimer t("runtime.serialize", 8.0 * 8 * double(n));
    const int depth = geometry::serialization_depth(s0.grid.data(), n);
    s0.code.resize(size_t(4 * n));
    const std::vector<CurveOrder>& orders = default_curve_orders();
    engine::parallel_for(0, 4, 1, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r)
        geometry::curve_codes(orders[size_t(r)], s0.grid.data(), nullptr, n, depth,
                              s0.code.data() + r * n);
    });
    s0.sort_rows();
  }
  {
    StageTimer st(&StageProfile::kernel_map);
    OpTimer t("runtime.kernel_map", 8.0 * 27 * double(n));
    s0.build_kernel_map();
  }
  const int64_t C0 = m.stdf->params.C;
  std::vector<float> feat(size_t(n * C0)), spare;  // [n, C0]
  {
    StageTimer st(&StageProfile::stdf);
    OpTimer t("runtime.stdf", 4.0 * 21 * double(n));
    engine::stdf_forward(kt, *m.stdf, in.feat, s0.order.data(), n, feat.data());
  }
  m.run_blocks(m.enc0, s0, feat, nullptr, spare);

  // Serialized pooling (PRE_Mamba.py:309-414, stride 2): clusters are the runs of equal
  // code[0] >> 3 along the z order, numbered in code order, headed by their smallest point.
  Stage s1;
  std::vector<int64_t> cluster(static_cast<size_t>(n));  // [n] point -> cluster
  std::vector<float> feat1;                              // [m, C1]
  {
    StageTimer st(&StageProfile::pool);
    OpTimer t("runtime.pool", 4.0 * 80 * double(n));
    // Cluster c is the z-order positions [bound[c], bound[c + 1]); the boundaries are found
    // serially (one compare per position), the rest runs per cluster in parallel.
    std::vector<int64_t> bound;  // [mc + 1]
    const int64_t* c0 = s0.code.data();
    const int64_t* po = s0.order.data();
    for (int64_t j = 0; j < n; ++j)
      if (j == 0 || (c0[po[j]] >> 3) != (c0[po[j - 1]] >> 3)) bound.push_back(j);
    bound.push_back(n);
    const int64_t mc = int64_t(bound.size()) - 1;
    std::vector<int64_t> head(static_cast<size_t>(mc));  // [mc] smallest point of each cluster
    engine::parallel_for(0, mc, 1024, [&](int64_t b, int64_t e) {
      for (int64_t c = b; c < e; ++c) {
        int64_t h = po[bound[size_t(c)]];
        for (int64_t j = bound[size_t(c)]; j < bound[size_t(c) + 1]; ++j) {
          cluster[size_t(po[j])] = c;
          h = std::min(h, po[j]);
        }
        head[size_t(c)] = h;
      }
    });
    s1.n = mc;
    const std::vector<int64_t> pr = perm.draw();
    s1.code.resize(size_t(4 * mc));
    for (int64_t r = 0; r < 4; ++r)
      for (int64_t c = 0; c < mc; ++c)
        s1.code[size_t(r * mc + c)] = s0.code[size_t(pr[size_t(r)] * n + head[size_t(c)])] >> 3;
    s1.sort_rows();
    s1.grid.resize(size_t(3 * mc));
    s1.tn.resize(size_t(mc));
    for (int64_t c = 0; c < mc; ++c) {
      for (int d = 0; d < 3; ++d)
        s1.grid[size_t(3 * c + d)] = s0.grid[size_t(3 * head[size_t(c)] + d)] >> 1;
      s1.tn[size_t(c)] = s0.tn[size_t(head[size_t(c)])];
    }
    // Features: max over the members of proj(feat) (bias before the max), then BN and GELU.
    const int64_t C1 = m.pool_proj.out;
    std::vector<float> projected(size_t(n * C1));  // [n, C1]
    m.pool_proj.apply(kt, feat.data(), C0, n, projected.data(), C1);
    flops::elementwise(double(n * C1));  // the max
    feat1.resize(size_t(mc * C1));
    engine::parallel_for(0, mc, 1024, [&](int64_t b, int64_t e) {
      for (int64_t c = b; c < e; ++c) {
        float* dst = feat1.data() + c * C1;
        std::fill(dst, dst + C1, -std::numeric_limits<float>::infinity());
        for (int64_t j = bound[size_t(c)]; j < bound[size_t(c) + 1]; ++j) {
          const float* src = projected.data() + po[j] * C1;
          for (int64_t k = 0; k < C1; ++k) dst[k] = std::max(dst[k], src[k]);
        }
      }
    });
    m.pool_norm.apply_gelu(kt, feat1.data(), mc);
    s1.build_kernel_map();
    // Stage 0's codes and grid served serialization, the kernel map and pooling: the decoder
    // reads its orders and kernel map only.
    std::vector<int64_t>().swap(s0.code);
    std::vector<int64_t>().swap(s0.grid);
  }
  {
    std::vector<float> spare1;
    m.run_blocks(m.enc1, s1, feat1, nullptr, spare1);
  }
  // Unpooling (PRE_Mamba.py:416-454): skip = GELU(BN(proj_skip(feat))), feat = skip +
  // GELU(BN(proj(pooled)))[cluster]; the sparse conv input keeps the skip branch.
  const int64_t Cu = m.unpool_proj.out;
  std::vector<float> skip(size_t(n * Cu));  // [n, Cu]
  {
    StageTimer st(&StageProfile::unpool);
    OpTimer t("runtime.unpool", 4.0 * 80 * double(n));
    std::vector<float> up(size_t(s1.n * Cu));  // [m, Cu]
    m.unpool_proj.apply(kt, feat1.data(), m.pool_proj.out, s1.n, up.data(), Cu);
    m.unpool_norm.apply_gelu(kt, up.data(), s1.n);
    m.unpool_skip.apply(kt, feat.data(), C0, n, skip.data(), Cu);
    m.skip_norm.apply_gelu(kt, skip.data(), n);
    flops::elementwise(double(n * Cu));  // the sum
    feat.resize(size_t(n * Cu));
    engine::parallel_for(0, n, 4096, [&](int64_t b, int64_t e) {
      for (int64_t i = b; i < e; ++i)
        for (int64_t c = 0; c < Cu; ++c)
          feat[size_t(i * Cu + c)] =
              skip[size_t(i * Cu + c)] + up[size_t(cluster[size_t(i)] * Cu + c)];
    });
  }
  m.run_blocks(m.dec0, s0, feat, &skip, spare);
  {
    StageTimer st(&StageProfile::head);
    OpTimer t("runtime.head", 4.0 * 18 * double(n));
    m.head.apply(kt, feat.data(), Cu, n, logits.data(), 2);
  }
  return logits;
}

LoadedNetwork load_network(const std::string& path) {
  const ModelFile f = read_model_file(path);
  engine::OwnedWeights w;
  for (const auto& [name, a] : f.state_dict) {
    const bool floating = a->dtype == pickle::DType::Float32 ||
                          a->dtype == pickle::DType::Float64 ||
                          a->dtype == pickle::DType::Float16 || a->dtype == pickle::DType::BFloat16;
    if (floating) w.put(name, a->shape, a->to_float());  // num_batches_tracked (int64) is unused
  }
  LoadedNetwork out;
  out.path = path;
  // As Checkpoint::parameter_count: floating tensors except the BatchNorm statistics.
  for (const auto& [name, a] : f.state_dict) {
    const auto ends = [&](const std::string& tail) {
      return name.size() >= tail.size() &&
             name.compare(name.size() - tail.size(), tail.size(), tail) == 0;
    };
    if (w.find(name).data && !ends(".running_mean") && !ends(".running_var"))
      out.parameters += a->numel();
  }
  try {
    out.network = std::make_unique<Network>(w);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(path + ": " + e.what());
  }
  out.threshold = f.threshold;
  out.threshold_rule = f.threshold_rule;
  return out;
}

}  // namespace premamba::runtime
