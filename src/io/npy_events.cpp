// .npy event files: one structured array with fields t, x, y, p (any order, any integer or float
// dtype; optional `label` and `prob`), as tonic and expelliarmus write them. We write the
// expelliarmus layout (t <i8, x <i2, y <i2, p |u1, packed) plus label |i1 / prob <f4 when present.
#include <cstring>

#include "io_internal.hpp"
#include "npy.hpp"

namespace premamba::io {
namespace {

EventBuffer events_from_array(const NpyArray& a, const std::string& file) {
  if (!a.structured)
    throw FormatError(file, "header",
                      "expected a structured array with fields t, x, y, p, "
                      "found a plain array");
  if (a.shape.size() != 1)
    throw FormatError(
        file, "header",
        "expected a 1-d structured array, found " + std::to_string(a.shape.size()) + " dimensions");
  EventBuffer ev;
  ev.t = a.column<int64_t>("t", file, "t (integer microseconds)");
  ev.x = a.column<uint16_t>("x", file, "x (uint16)");
  ev.y = a.column<uint16_t>("y", file, "y (uint16)");
  // Polarity: 0/1 as written by OpenEB/expelliarmus; -1/+1 (tonic on some datasets) maps to 0/1.
  const auto p = a.column<double>("p", file, "p");
  ev.p.resize(p.size());
  for (size_t i = 0; i < p.size(); ++i) {
    if (p[i] == 1.0)
      ev.p[i] = 1;
    else if (p[i] == 0.0 || p[i] == -1.0)
      ev.p[i] = 0;
    else
      throw FormatError(file, "element " + std::to_string(i) + " of field 'p'",
                        "polarity " + std::to_string(p[i]) + ", expected 0/1 or -1/+1");
  }
  if (a.field("label")) {
    ev.label = a.column<int8_t>("label", file, "label (-1, 0 or 1)");
    for (size_t i = 0; i < ev.label.size(); ++i)
      if (ev.label[i] < -1 || ev.label[i] > 1)
        throw FormatError(file, "element " + std::to_string(i) + " of field 'label'",
                          "label " + std::to_string(ev.label[i]) + ", expected -1, 0 or 1");
  }
  if (a.field("prob")) ev.prob = a.column<float>("prob", file, "prob");
  return ev;
}

/// Streams: the chunks go to a ColumnSpool, and close() writes the header (which needs the
/// count) and the interleaved records block by block.
class NpyWriter final : public EventWriter {
 public:
  NpyWriter(std::string path, WriteOptions o)
      : out_(path), spool_(std::move(path), o.write_labels) {}
  void write(const EventBuffer& chunk) override {
    for (size_t i = 0; i < chunk.size(); ++i)
      if (chunk.x[i] > 32767 || chunk.y[i] > 32767)
        throw std::invalid_argument(out_.path() + ": event " + std::to_string(spool_.size() + i) +
                                    " at (" + std::to_string(chunk.x[i]) + ", " +
                                    std::to_string(chunk.y[i]) +
                                    "): .npy events store x, y as int16");
    spool_.append(chunk);
  }
  void close() override {
    if (closed_) return;
    closed_ = true;
    using C = ColumnSpool;
    const bool labels = spool_.has(C::Label), probs = spool_.has(C::Prob);
    std::string descr = "[('t', '<i8'), ('x', '<i2'), ('y', '<i2'), ('p', '|u1')";
    size_t rec = 13;
    if (labels) descr += ", ('label', '|i1')", rec += 1;
    if (probs) descr += ", ('prob', '<f4')", rec += 4;
    descr += "]";
    const uint64_t n = spool_.size();
    const auto header = make_npy(descr, {n}, nullptr, 0);
    out_.write(header.data(), header.size());
    constexpr size_t kBlock = size_t(1) << 20;
    EventBuffer b;
    std::vector<uint8_t> data;
    for (uint64_t at = 0; at < n; at += kBlock) {
      const size_t m = size_t(std::min<uint64_t>(kBlock, n - at));
      b.x.resize(m), b.y.resize(m), b.t.resize(m), b.p.resize(m);
      spool_.read(C::X, at, m, b.x.data());
      spool_.read(C::Y, at, m, b.y.data());
      spool_.read(C::T, at, m, b.t.data());
      spool_.read(C::P, at, m, b.p.data());
      if (labels) b.label.resize(m), spool_.read(C::Label, at, m, b.label.data());
      if (probs) b.prob.resize(m), spool_.read(C::Prob, at, m, b.prob.data());
      data.resize(m * rec);
      for (size_t i = 0; i < m; ++i) {
        uint8_t* r = data.data() + i * rec;
        const int16_t xx = int16_t(b.x[i]), yy = int16_t(b.y[i]);
        std::memcpy(r, &b.t[i], 8);
        std::memcpy(r + 8, &xx, 2);
        std::memcpy(r + 10, &yy, 2);
        r[12] = b.p[i];
        size_t o = 13;
        if (labels) r[o++] = uint8_t(b.label[i]);
        if (probs) std::memcpy(r + o, &b.prob[i], 4);
      }
      out_.write(data.data(), data.size());
    }
    out_.commit();
  }

 private:
  AtomicFile out_;
  ColumnSpool spool_;
  bool closed_ = false;
};

}  // namespace

EventBuffer parse_npy_events(const std::vector<uint8_t>& bytes, const std::string& file) {
  return events_from_array(parse_npy(bytes.data(), bytes.size(), file), file);
}

namespace {

/// Streams the records of a structured .npy: the header once, then chunks of records.
class NpyEventReader final : public EventReader {
 public:
  NpyEventReader(std::unique_ptr<ByteSource> src, const ReadOptions& o) : src_(std::move(src)) {
    // numpy headers are a few hundred bytes; 1 MiB bounds what a corrupt length can make us read.
    std::vector<uint8_t> head(size_t(std::min<uint64_t>(src_->size(), 1 << 20)));
    src_->read_exact(0, head.data(), head.size(), "the .npy header");
    layout_ = parse_npy_header(head.data(), head.size(), src_->size(), src_->name());
    if (!layout_.structured)
      throw FormatError(src_->name(), "header",
                        "expected a structured array with fields t, x, y, p, found a plain array");
    if (layout_.shape.size() != 1)
      throw FormatError(src_->name(), "header",
                        "expected a 1-d structured array, found " +
                            std::to_string(layout_.shape.size()) + " dimensions");
    info_.path = src_->name();
    info_.format = Format::Npy;
    info_.geometry = o.geometry;
    info_.has_labels = layout_.field("label") != nullptr;
  }
  const StreamInfo& info() const override { return info_; }
  double progress() const override {
    return layout_.count() ? double(next_) / double(layout_.count()) : 1.0;
  }
  void decode(EventBuffer& out, size_t max_events) override {
    const uint64_t k = std::min<uint64_t>(max_events, layout_.count() - next_);
    if (k == 0) return;
    NpyArray part = layout_;
    part.shape = {k};
    part.data.resize(size_t(k * layout_.record_size));
    src_->read_exact(layout_.data_offset + next_ * layout_.record_size, part.data.data(),
                     part.data.size(), ".npy records");
    const std::string where = src_->name() + " (records from " + std::to_string(next_) + ")";
    out = events_from_array(part, where);
    out.geometry = info_.geometry;
    const Geometry& g = info_.geometry;
    if (g.known())
      for (size_t i = 0; i < out.size(); ++i)
        if (out.x[i] >= g.width || out.y[i] >= g.height)
          throw FormatError(src_->name(), "record " + std::to_string(next_ + i),
                            "(x, y) = (" + std::to_string(out.x[i]) + ", " +
                                std::to_string(out.y[i]) + ") outside the " +
                                std::to_string(g.width) + "x" + std::to_string(g.height) +
                                " geometry (override with --geometry WxH)");
    next_ += k;
  }

 private:
  std::unique_ptr<ByteSource> src_;
  NpyArray layout_;  // header only
  StreamInfo info_;
  uint64_t next_ = 0;
};

}  // namespace

std::unique_ptr<EventReader> make_npy_reader(std::unique_ptr<ByteSource> src,
                                             const ReadOptions& o) {
  return std::make_unique<NpyEventReader>(std::move(src), o);
}

std::unique_ptr<EventWriter> make_npy_writer(const std::string& path, const Geometry& g,
                                             const WriteOptions& o) {
  for (int v : {g.width, g.height})
    if (v > 32767)
      throw std::invalid_argument(path + ": .npy events store x, y as int16; geometry too large");
  return std::make_unique<NpyWriter>(path, o);
}

}  // namespace premamba::io
