// EventRain-27K windows: .npz (zip of x.npy, y.npy, t.npy, p.npy; numpy savez = stored,
// savez_compressed = deflate) with any integer or whole-valued float dtype. Optional members
// label.npy (int, -1/0/1) and prob.npy (float). Label files: .npy or single-array .npz.
#include <algorithm>

#include "io_internal.hpp"
#include "npy.hpp"
#include "zip.hpp"

namespace premamba::io {
namespace {

std::string member_base(const std::string& name) {
  std::string b = name.substr(name.find_last_of('/') + 1);
  if (b.size() > 4 && b.compare(b.size() - 4, 4, ".npy") == 0) b.resize(b.size() - 4);
  return b;
}

NpyArray read_member(const ByteSource& src, const ZipEntry& z) {
  const auto bytes = zip_read(src, z);
  NpyArray a = parse_npy(bytes.data(), bytes.size(), src.name() + ":" + z.name);
  if (a.structured)
    throw FormatError(src.name() + ":" + z.name, "header", "expected a plain numeric array");
  if (!(a.shape.size() == 1 || (a.shape.size() == 2 && a.shape[1] == 1)))
    throw FormatError(src.name() + ":" + z.name, "header", "expected a 1-d array (or N x 1)");
  return a;
}

/// Streams: the chunks go to a ColumnSpool, and close() writes each column as one member
/// (x.npy, y.npy, t.npy, p.npy, then label.npy / prob.npy), block by block.
class NpzWriter final : public EventWriter {
 public:
  NpzWriter(std::string path, WriteOptions o)
      : out_(path), spool_(std::move(path), o.write_labels), opt_(o) {}
  void write(const EventBuffer& chunk) override { spool_.append(chunk); }
  void close() override {
    if (closed_) return;
    closed_ = true;
    using C = ColumnSpool;
    ZipStreamWriter zip(out_);
    const uint64_t n = spool_.size();
    // The dtypes of EventRain-27K files: x, y, p int64-compatible; we keep them compact.
    const struct {
      C::Column column;
      const char *name, *descr;
    } members[] = {
        {C::X, "x.npy", "'<u2'"},         {C::Y, "y.npy", "'<u2'"},
        {C::T, "t.npy", "'<i8'"},         {C::P, "p.npy", opt_.signed_polarity ? "'|i1'" : "'|u1'"},
        {C::Label, "label.npy", "'|i1'"}, {C::Prob, "prob.npy", "'<f4'"}};
    std::vector<uint8_t> block;
    for (const auto& m : members) {
      if (!spool_.has(m.column)) continue;
      zip.begin(m.name, opt_.compress);
      const auto header = make_npy(m.descr, {n}, nullptr, 0);
      zip.data(header.data(), header.size());
      const size_t item = C::kItemSize[m.column];
      constexpr size_t kBlock = size_t(1) << 20;
      for (uint64_t at = 0; at < n; at += kBlock) {
        const size_t k = size_t(std::min<uint64_t>(kBlock, n - at));
        block.resize(k * item);
        spool_.read(m.column, at, k, block.data());
        if (m.column == C::P && opt_.signed_polarity)
          for (auto& v : block) v = v ? 1 : uint8_t(-1);  // int8 -1 / +1
        zip.data(block.data(), block.size());
      }
      zip.end();
    }
    zip.finish();
    out_.commit();
  }

 private:
  AtomicFile out_;
  ColumnSpool spool_;
  WriteOptions opt_;
  bool closed_ = false;
};

}  // namespace

EventBuffer parse_npz_events(const ByteSource& src) {
  const auto entries = zip_list(src);
  auto find = [&](const char* key) -> const ZipEntry* {
    for (const auto& e : entries)
      if (member_base(e.name) == key) return &e;
    return nullptr;
  };
  EventBuffer ev;
  std::string names;
  for (const auto& e : entries) names += (names.empty() ? "" : ", ") + e.name;
  for (const char* key : {"x", "y", "t", "p"})
    if (!find(key))
      throw FormatError(src.name(), "member " + std::string(key) + ".npy",
                        "missing (an event window needs x, y, t, p; found: " + names + ")");
  const std::string f = src.name();
  ev.x = read_member(src, *find("x")).column<uint16_t>("", f + ":x.npy", "x (uint16)");
  ev.y = read_member(src, *find("y")).column<uint16_t>("", f + ":y.npy", "y (uint16)");
  ev.t = read_member(src, *find("t")).column<int64_t>("", f + ":t.npy", "t (integer microseconds)");
  const auto p = read_member(src, *find("p")).column<double>("", f + ":p.npy", "p");
  ev.p.resize(p.size());
  for (size_t i = 0; i < p.size(); ++i) {
    if (p[i] != 0 && p[i] != 1 && p[i] != -1)
      throw FormatError(f + ":p.npy", "element " + std::to_string(i),
                        "polarity " + std::to_string(p[i]) + ", expected 0/1 or -1/+1");
    ev.p[i] = p[i] > 0 ? 1 : 0;
  }
  if (const ZipEntry* l = find("label"))
    ev.label = read_member(src, *l).column<int8_t>("", f + ":label.npy", "label (-1, 0 or 1)");
  if (const ZipEntry* pr = find("prob"))
    ev.prob = read_member(src, *pr).column<float>("", f + ":prob.npy", "prob (float)");
  const size_t n = ev.t.size();
  auto check = [&](size_t m, const char* key) {
    if (m != n)
      throw FormatError(f, "member " + std::string(key) + ".npy",
                        "has " + std::to_string(m) + " elements, t has " + std::to_string(n));
  };
  check(ev.x.size(), "x");
  check(ev.y.size(), "y");
  check(ev.p.size(), "p");
  if (ev.has_labels()) check(ev.label.size(), "label");
  if (ev.has_probability()) check(ev.prob.size(), "prob");
  for (size_t i = 0; i < ev.label.size(); ++i)
    if (ev.label[i] < -1 || ev.label[i] > 1)
      throw FormatError(f + ":label.npy", "element " + std::to_string(i),
                        "label " + std::to_string(ev.label[i]) + ", expected -1, 0 or 1");
  return ev;
}

std::vector<int8_t> parse_label_file(const ByteSource& src) {
  uint8_t magic[4] = {};
  src.read_at(0, magic, 4);
  NpyArray a;
  std::string where = src.name();
  if (magic[0] == 'P' && magic[1] == 'K') {
    const auto entries = zip_list(src);
    if (entries.empty()) throw FormatError(src.name(), "", "label archive has no arrays");
    const ZipEntry* pick = &entries[0];
    for (const auto& e : entries)
      if (member_base(e.name) == "label" || member_base(e.name) == "labels") pick = &e;
    a = read_member(src, *pick);
    where += ":" + pick->name;
  } else {
    const auto bytes = slurp(src);
    a = parse_npy(bytes.data(), bytes.size(), src.name());
  }
  if (a.structured || a.shape.size() > 2 || (a.shape.size() == 2 && a.shape[1] != 1))
    throw FormatError(where, "header", "expected a 1-d label array");
  auto l = a.column<int8_t>("", where, "label (-1, 0 or 1)");
  for (size_t i = 0; i < l.size(); ++i)
    if (l[i] < -1 || l[i] > 1)
      throw FormatError(where, "element " + std::to_string(i),
                        "label " + std::to_string(l[i]) + ", expected -1, 0 or 1");
  return l;
}

std::unique_ptr<EventReader> make_npz_reader(std::unique_ptr<ByteSource> src,
                                             const ReadOptions& o) {
  EventBuffer ev = parse_npz_events(*src);
  ev.geometry = o.geometry;
  settle_geometry(ev, src->name());
  StreamInfo info;
  info.path = src->name();
  info.format = Format::Npz;
  return std::make_unique<BufferedReader>(std::move(info), std::move(ev));
}

std::unique_ptr<EventWriter> make_npz_writer(const std::string& path, const Geometry& g,
                                             const WriteOptions& o) {
  return std::make_unique<NpzWriter>(path, o);
}

}  // namespace premamba::io
