// PRE-Mamba network (PRE_Mamba.py): blocks, serialized pooling / unpooling, the U-Net.
#include <algorithm>
#include <chrono>
#include <limits>
#include <numeric>

#include "engine/fused_torch.hpp"
#include "model/counted.hpp"
#include "premamba/ops/mlp_train.hpp"
#include "premamba/ops/segment_reduce.hpp"
#include "premamba/ops/submanifold_conv.hpp"
#include "premamba/pre_mamba.hpp"
#include "premamba/profile.hpp"

namespace premamba {

namespace {
std::shared_ptr<torch::nn::Module> container(torch::nn::Module& parent, const std::string& name) {
  return parent.register_module(name, std::make_shared<torch::nn::Module>());
}
torch::nn::BatchNorm1d batch_norm(int64_t c) {
  return torch::nn::BatchNorm1d(torch::nn::BatchNorm1dOptions(c).eps(1e-3));
}
torch::nn::LayerNorm layer_norm(int64_t c) {
  return torch::nn::LayerNorm(torch::nn::LayerNormOptions({c}).eps(1e-5));
}
}  // namespace

// timm drop_path on x [n, C]: rows zeroed with probability p, the others scaled by 1 / (1 - p).
// drop_path_scales: the row scales [n] (undefined when none apply), one draw per row.
static torch::Tensor drop_path_scales(const torch::Tensor& x, double p, bool training) {
  if (!training || p <= 0) return {};
  const double keep = 1.0 - p;
  const torch::Tensor mask = torch::empty({x.size(0), 1}, x.options()).bernoulli_(keep);
  return (keep > 0 ? mask / keep : mask).view({-1});
}
static torch::Tensor drop_path_rows(const torch::Tensor& x, double p, bool training) {
  const torch::Tensor s = drop_path_scales(x, p, training);
  return s.defined() ? x * s.unsqueeze(1) : x;
}

const KernelMap& PointState::kernel_map() {
  StageTimer timer(&StageProfile::kernel_map);
  if (kmap) return *kmap;
  OpTimer t("model.kernel_map", 8.0 * 27 * double(grid_coord.size(0)));
  kmap = std::make_shared<KernelMap>(batch, grid_coord);
  return *kmap;
}

const MssmSequences& PointState::mssm_layout(int64_t k, int64_t gather_num) {
  if (mssm.size() != size_t(serial.order.size(0))) mssm.assign(size_t(serial.order.size(0)), {});
  auto& slot = mssm.at(size_t(k));
  if (!slot || slot->BT != slot->B * gather_num)
    slot = std::make_shared<MssmSequences>(
        mssm_sequences(serial.order[k], serial.inverse[k], bt, offset, gather_num));
  return *slot;
}

SubMConv3dImpl::SubMConv3dImpl(int64_t in, int64_t out) {
  weight = register_parameter("weight", torch::zeros({out, 3, 3, 3, in}));
  bias = register_parameter("bias", torch::zeros({out}));
}

torch::Tensor SubMConv3dImpl::forward(const torch::Tensor& x, const KernelMap& kmap) {
  return ops::submanifold_conv3d(x, kmap, weight, bias);
}

torch::Tensor SubMConv3dImpl::forward(const torch::Tensor& x,
                                      std::shared_ptr<const KernelMap> kmap) {
  return ops::submanifold_conv3d_autograd(x, std::move(kmap), weight, bias);
}

BlockImpl::BlockImpl(int64_t c, int64_t order, int64_t gather_num) : order_index(order) {
  auto cpe = container(*this, "cpe");
  cpe_conv = cpe->register_module("0", SubMConv3d(c, c));
  cpe_linear = cpe->register_module("1", torch::nn::Linear(c, c));
  cpe_norm = cpe->register_module("2", layer_norm(c));
  norm1 = register_module("norm1", torch::nn::Sequential(layer_norm(c)));
  attn = register_module("attn", MultiScaleStateSpaceModelBlock(c, gather_num, order));
  norm2 = register_module("norm2", torch::nn::Sequential(layer_norm(c)));
  auto mlp = container(*container(*this, "mlp"), "0");
  fc1 = mlp->register_module("fc1", torch::nn::Linear(c, 4 * c));
  fc2 = mlp->register_module("fc2", torch::nn::Linear(4 * c, c));
}

void BlockImpl::forward(PointState& p) {
  p.kernel_map();  // built once per stage, reused by its blocks (the graph holds a reference)
  if (fast_path_applies(*this, p.feat)) {
    // The fused block (src/engine/block_fused.cpp): the same result, on the real rows only.
    const engine::KernelTable& kt = engine::kernels();
    const auto& pb =
        engine::prepared_for(fast_, *this, kt, [&] { return engine::prepare_block(*this, kt); });
    const int64_t k = order_index % p.serial.order.size(0);
    const MssmSequences& seq = p.mssm_layout(k, attn->gather_num);
    StageTimer timer(&StageProfile::block);
    p.feat = engine::block_forward(kt, pb, p.feat, p.sparse_feat, *p.kmap, seq);
    p.sparse_feat = p.feat;
    return;
  }
  torch::Tensor x;
  const double bytes = 4.0 * double(p.feat.numel());  // one [n, C] pass
  {
    // cpe: positional encoding by the submanifold conv over sparse_conv_feat
    // (PRE_Mamba.py:283-289).
    StageTimer timer(&StageProfile::cpe);
    torch::Tensor conv;
    {
      OpTimer t("ref.cpe.sparse_conv (SubMConv3d)", bytes * 2 + 4.0 * double(p.kmap->pair_count()));
      conv = cpe_conv->forward(p.sparse_feat, p.kmap);
    }
    OpTimer t("ref.cpe.tail (Linear, LayerNorm, residual)", bytes * 3);
    x = p.feat + counted::layer_norm(cpe_norm, counted::linear(cpe_linear, conv));
    flops::elementwise(double(x.numel()));  // residual
  }
  {
    StageTimer timer(&StageProfile::mssm);
    const int64_t k = order_index % p.serial.order.size(0);
    torch::Tensor h;
    {
      OpTimer t("ref.norm1", bytes * 2);
      h = counted::layer_norm(norm1, x);
    }
    const MssmSequences& seq = p.mssm_layout(k, attn->gather_num);
    const torch::Tensor a = attn->forward(h, seq);
    OpTimer t("ref.attn residual", bytes * 3);
    x = x + drop_path_rows(a, drop_path, is_training());
    flops::elementwise(double(x.numel()));  // residual
  }
  {
    StageTimer timer(&StageProfile::mlp);
    if (fused_training_applies(x)) {
      // Training with the fast engine: the fused branch (ops/mlp_train.hpp). The DropPath mask
      // is drawn as drop_path_rows draws it, so both engines see the same random stream.
      x = ops::mlp_block_fused(x, *norm2->ptr<torch::nn::LayerNormImpl>(0), *fc1, *fc2,
                               drop_path_scales(x, drop_path, is_training()));
    } else {
      OpTimer t("ref.mlp (LayerNorm, fc1, GELU, fc2, residual)", bytes * 2);
      x = x + drop_path_rows(counted::linear(fc2, counted::gelu(counted::linear(
                                                      fc1, counted::layer_norm(norm2, x)))),
                             drop_path, is_training());
      flops::elementwise(double(x.numel()));  // residual
    }
  }
  p.feat = x;
  p.sparse_feat = x;
}

SerializedPoolingImpl::SerializedPoolingImpl(int64_t in, int64_t out) {
  proj = register_module("proj", torch::nn::Linear(in, out));
  norm = register_module("norm", torch::nn::Sequential(batch_norm(out)));
}

PointState SerializedPoolingImpl::forward(const PointState& p, OrderPermutation& perm,
                                          torch::Tensor& cluster) {
  // PRE_Mamba.py:309-414 with stride 2 (pooling depth 1): clusters are the points whose codes
  // agree above the lowest 3 bits.
  const torch::Tensor code = torch::bitwise_right_shift(p.serial.code, 3);  // [4, n]
  const int64_t n = code.size(1);
  // Clusters = runs of equal code[0] >> 3 along the stage's z order (serial.order[0] sorts
  // code[0]), numbered in ascending code: torch.unique(sorted=True)'s inverse. The head of a
  // cluster is its smallest point index (what the stable sort of the official code yields, see
  // golden/README.md).
  cluster = torch::empty({n}, torch::kInt64);  // [n]
  std::vector<int64_t> head_v, count_v;
  {
    const int64_t* c0 = code.data_ptr<int64_t>();  // row 0
    const torch::Tensor ord = p.serial.order[0].contiguous();
    const int64_t* po = ord.data_ptr<int64_t>();
    int64_t* pc = cluster.data_ptr<int64_t>();
    for (int64_t j = 0; j < n; ++j) {
      const int64_t i = po[j];
      if (j == 0 || c0[i] != c0[po[j - 1]]) {
        head_v.push_back(i);
        count_v.push_back(0);
      }
      pc[i] = int64_t(head_v.size()) - 1;
      head_v.back() = std::min(head_v.back(), i);
      ++count_v.back();
    }
  }
  const int64_t m = int64_t(head_v.size());
  const torch::Tensor head = torch::tensor(head_v, torch::kInt64);     // [m]
  const torch::Tensor counts = torch::tensor(count_v, torch::kInt64);  // [m]
  PointState q;
  torch::Tensor new_code = code.index_select(1, head);  // [4, m]
  const std::vector<int64_t> pr = perm.draw();
  const torch::Tensor prt = torch::tensor(pr, torch::kInt64);
  q.serial.code = new_code.index_select(0, prt).contiguous();
  sort_code_rows(q.serial.code, q.serial.order, q.serial.inverse);
  q.serial.depth = p.serial.depth - 1;
  // Features: max over cluster members of proj(feat) (bias before the max), then BN and GELU.
  const torch::Tensor projected = counted::linear(proj, p.feat);                  // [n, out]
  const torch::Tensor pooled = ops::segment_max_autograd(projected, cluster, m);  // [m, out]
  flops::elementwise(double(projected.numel()));                                  // the max
  flops::batch_norm(double(pooled.numel()));
  q.feat = counted::gelu(norm->forward(pooled));
  q.sparse_feat = q.feat;
  // Geometry of the heads; coordinates are the cluster means.
  q.coord = torch::zeros({m, 3}, p.coord.options()).index_add_(0, cluster, p.coord) /
            counts.unsqueeze(1).to(p.coord.dtype());
  q.grid_coord = torch::bitwise_right_shift(p.grid_coord.index_select(0, head), 1);
  q.tn = p.tn.index_select(0, head);
  q.batch = p.batch.index_select(0, head);
  q.bt = window_major_index(q.tn, q.batch);
  // Offsets of the pooled batch: cumulative cluster counts per batch element.
  const int64_t B = p.offset.size(0);
  q.offset = torch::bincount(q.batch, {}, B).cumsum(0);
  perm_used = pr;
  return q;
}

SerializedUnpoolingImpl::SerializedUnpoolingImpl(int64_t in, int64_t skip, int64_t out) {
  proj =
      register_module("proj", torch::nn::Sequential(torch::nn::Linear(in, out), batch_norm(out)));
  proj_skip = register_module("proj_skip",
                              torch::nn::Sequential(torch::nn::Linear(skip, out), batch_norm(out)));
}

void SerializedUnpoolingImpl::forward(PointState& parent, const PointState& pooled,
                                      const torch::Tensor& cluster) {
  // proj / proj_skip = Sequential(Linear, BatchNorm1d).
  const auto count_branch = [](torch::nn::Sequential s, const torch::Tensor& x) {
    const auto& lin = *s->ptr<torch::nn::LinearImpl>(0);
    counted::count(lin, x);
    flops::batch_norm(double(x.size(0) * lin.options.out_features()));
  };
  count_branch(proj, pooled.feat);
  count_branch(proj_skip, parent.feat);
  const torch::Tensor up = counted::gelu(proj->forward(pooled.feat));
  const torch::Tensor skip = counted::gelu(proj_skip->forward(parent.feat));
  flops::elementwise(double(skip.numel()));  // the sum
  parent.feat = skip + up.index_select(0, cluster);
  parent.sparse_feat = skip;  // PRE_Mamba.py:416-454: sparse_conv_feat keeps the skip branch
}

PreMambaImpl::PreMambaImpl() {
  auto backbone = container(*this, "backbone");
  embedding = backbone->register_module("embedding", StdfEmbedding(16));
  auto enc = container(*backbone, "enc");
  auto e0 = container(*enc, "enc0");
  auto e1 = container(*enc, "enc1");
  for (int i = 0; i < 2; ++i)
    enc0.push_back(e0->register_module("block" + std::to_string(i), Block(16, i)));
  down = e1->register_module("down", SerializedPooling(16, 32));
  for (int i = 0; i < 4; ++i)
    enc1.push_back(e1->register_module("block" + std::to_string(i), Block(32, i)));
  auto dec = container(*backbone, "dec");
  auto d0 = container(*dec, "dec0");
  up = d0->register_module("up", SerializedUnpooling(32, 16, 16));
  for (int i = 0; i < 2; ++i)
    dec0.push_back(d0->register_module("block" + std::to_string(i), Block(16, i)));
  auto head = register_module("seg_head", std::make_shared<torch::nn::Module>());
  seg_head = head->register_module("0", torch::nn::Linear(16, 2));
}

torch::Tensor PreMambaImpl::forward(const torch::Tensor& feat, const torch::Tensor& grid_coord,
                                    const torch::Tensor& tn, const torch::Tensor& offset,
                                    OrderPermutation& perm, ForwardTrace* trace) {
  PointState p;
  p.offset = offset.to(torch::kInt64);
  p.batch = batch_from_offset(p.offset);
  p.grid_coord = grid_coord.to(torch::kInt64);
  p.tn = tn.flatten().to(torch::kInt64);
  p.bt = window_major_index(p.tn, p.batch);
  p.coord = feat.slice(1, 0, 3);
  {
    StageTimer timer(&StageProfile::serialize);
    OpTimer t("model.serialize", 8.0 * 8 * double(p.grid_coord.size(0)));
    p.serial = serialize(p.grid_coord, p.batch, default_curve_orders());
  }
  {
    StageTimer timer(&StageProfile::stdf);
    OpTimer t("model.stdf", 4.0 * 21 * double(feat.size(0)));
    p.feat = embedding->forward(feat, p.serial.order[0], p.offset);
  }
  p.sparse_feat = p.feat;
  if (trace) trace->stdf_out = p.feat;
  for (auto& b : enc0) {
    b->forward(p);
    if (trace) trace->block_out.push_back(p.feat);
  }
  if (trace) trace->enc0_out = p.feat;
  torch::Tensor cluster;
  PointState q;
  {
    StageTimer timer(&StageProfile::pool);
    OpTimer t("model.pool", 4.0 * 80 * double(p.feat.size(0)));
    q = down->forward(p, perm, cluster);
  }
  if (trace) {
    trace->pooled_feat = q.feat;
    trace->order_perm = down->perm_used;
    trace->pooling_inverse = cluster;
  }
  for (auto& b : enc1) {
    b->forward(q);
    if (trace) trace->block_out.push_back(q.feat);
  }
  if (trace) {
    trace->enc1_out = q.feat;
    trace->stage1 = q;
  }
  {
    StageTimer timer(&StageProfile::unpool);
    OpTimer t("model.unpool", 4.0 * 80 * double(p.feat.size(0)));
    up->forward(p, q, cluster);
  }
  if (trace) {
    trace->unpool_feat = p.feat;
    trace->unpool_sparse = p.sparse_feat;
  }
  for (auto& b : dec0) {
    b->forward(p);
    if (trace) trace->block_out.push_back(p.feat);
  }
  if (trace) trace->dec0_out = p.feat;
  StageTimer timer(&StageProfile::head);
  OpTimer t("model.head", 4.0 * 18 * double(p.feat.size(0)));
  return counted::linear(seg_head, p.feat);
}

}  // namespace premamba
