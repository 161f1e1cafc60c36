// HDF5 in the DSEC layout: round trips through our writer, streaming reads, the ms_to_idx index
// checked with the HDF5 C API, files built by hand with other dtypes and malformed layouts,
// filters that cannot be loaded, failed writes and truncated files.
#if __has_include(<hdf5.h>)
#include <hdf5.h>
#else
#include <hdf5/serial/hdf5.h>  // Debian keeps the serial headers here
#endif

#include <filesystem>
#include <functional>
#include <limits>
#include <tuple>

#include "io/io_internal.hpp"
#include "premamba/error.hpp"
#include "premamba/io.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

namespace {

/// Minimal RAII for the test's own HDF5 calls.
struct Id {
  hid_t id;
  herr_t (*closer)(hid_t);
  Id(hid_t i, herr_t (*c)(hid_t)) : id(i), closer(c) { EXPECT_GE(i, 0) << "HDF5 call failed"; }
  ~Id() {
    if (id >= 0) closer(id);
  }
  Id(const Id&) = delete;
  Id& operator=(const Id&) = delete;
  operator hid_t() const { return id; }
};

void quiet_hdf5() {
  H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
}

/// A 1-d dataset `name` of `file_type` holding `values` (converted by HDF5), optionally chunked
/// with a filter pipeline set up by `dcpl_setup`.
void put_dataset(hid_t file, const char* name, hid_t file_type, const std::vector<int64_t>& values,
                 const std::function<void(hid_t)>& dcpl_setup = {}) {
  const hsize_t n = values.size();
  Id space(H5Screate_simple(1, &n, nullptr), H5Sclose);
  Id dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
  if (dcpl_setup) dcpl_setup(dcpl);
  Id ds(H5Dcreate2(file, name, file_type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT), H5Dclose);
  if (n) {
    ASSERT_GE(H5Dwrite(ds, H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, values.data()), 0);
  }
}

void put_scalar_i64(hid_t file, const char* name, int64_t v) {
  Id space(H5Screate(H5S_SCALAR), H5Sclose);
  Id ds(H5Dcreate2(file, name, H5T_STD_I64LE, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
        H5Dclose);
  ASSERT_GE(H5Dwrite(ds, H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, &v), 0);
}

void put_attribute(hid_t file, const char* name, int v) {
  Id space(H5Screate(H5S_SCALAR), H5Sclose);
  Id a(H5Acreate2(file, name, H5T_STD_I32LE, space, H5P_DEFAULT, H5P_DEFAULT), H5Aclose);
  ASSERT_GE(H5Awrite(a, H5T_NATIVE_INT, &v), 0);
}

/// Builds a file with an "events" group; `fill` adds the datasets.
void build_file(const std::string& path, const std::function<void(hid_t)>& fill) {
  quiet_hdf5();
  Id f(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT), H5Fclose);
  Id g(H5Gcreate2(f, "events", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
  fill(f);
}

template <typename T>
std::vector<int64_t> as_i64(const std::vector<T>& v) {
  return {v.begin(), v.end()};
}

/// Writes `ev` in the DSEC layout by hand (uint16/uint16/uint32/uint8, t relative to t_offset).
void build_dsec(const std::string& path, const EventBuffer& ev, int64_t t_offset) {
  build_file(path, [&](hid_t f) {
    std::vector<int64_t> t;
    for (int64_t v : ev.t) t.push_back(v - t_offset);
    put_dataset(f, "events/x", H5T_STD_U16LE, as_i64(ev.x));
    put_dataset(f, "events/y", H5T_STD_U16LE, as_i64(ev.y));
    put_dataset(f, "events/t", H5T_STD_U32LE, t);
    put_dataset(f, "events/p", H5T_STD_U8LE, as_i64(ev.p));
    put_scalar_i64(f, "t_offset", t_offset);
  });
}

std::vector<int64_t> read_dataset(hid_t file, const char* name) {
  Id ds(H5Dopen2(file, name, H5P_DEFAULT), H5Dclose);
  Id space(H5Dget_space(ds), H5Sclose);
  const hssize_t n = H5Sget_simple_extent_npoints(space);
  std::vector<int64_t> v(size_t(std::max<hssize_t>(n, 0)));
  if (!v.empty()) {
    EXPECT_GE(H5Dread(ds, H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, v.data()), 0);
  }
  return v;
}

bool has(const std::string& s, const std::string& part) {
  return s.find(part) != std::string::npos;
}

}  // namespace

TEST(Hdf5, RoundTrip) {
  TempDir dir;
  const EventBuffer ev = random_events(30000, 640, 480, 11);
  const std::string path = dir.file("events.h5");
  write_events(path, ev);
  EXPECT_EQ(detect_format(path), Format::Hdf5);
  auto r = open_reader(path);
  EXPECT_EQ(r->info().format, Format::Hdf5);
  EXPECT_EQ(r->info().geometry, (Geometry{640, 480}));
  EXPECT_FALSE(r->info().has_labels);
  const EventBuffer back = read_events(path);
  EXPECT_EQ(back.geometry, ev.geometry);
  EXPECT_FALSE(back.has_labels());
  expect_same_events(back, ev);
  EXPECT_TRUE(std::filesystem::exists(path));
  EXPECT_EQ(std::distance(std::filesystem::directory_iterator(dir.path()), {}), 1)
      << "temporary left behind";
}

TEST(Hdf5, RoundTripWithLabels) {
  TempDir dir;
  const EventBuffer ev = random_events(20000, 346, 260, 12, true);
  const std::string path = dir.file("labelled.hdf5");
  write_events(path, ev);
  auto r = open_reader(path);
  EXPECT_TRUE(r->info().has_labels);
  const EventBuffer back = read_events(path);
  ASSERT_TRUE(back.has_labels());
  expect_same_events(back, ev, true);

  WriteOptions no_labels;
  no_labels.write_labels = false;
  write_events(dir.file("plain.h5"), ev, no_labels);
  const EventBuffer plain = read_events(dir.file("plain.h5"));
  EXPECT_FALSE(plain.has_labels());
  expect_same_events(plain, ev);
}

TEST(Hdf5, LargeAbsoluteTimesAndUncompressed) {
  TempDir dir;
  EventBuffer ev = random_events(5000, 640, 480, 13);
  const int64_t base = 49599300523;  // a DSEC-like absolute t_offset
  for (auto& t : ev.t) t += base;
  WriteOptions wo;
  wo.compress = false;
  write_events(dir.file("abs.h5"), ev, wo);
  expect_same_events(read_events(dir.file("abs.h5")), ev);
  Id f(H5Fopen(dir.file("abs.h5").c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  EXPECT_EQ(read_dataset(f, "t_offset"), std::vector<int64_t>{ev.t[0]});
  EXPECT_EQ(read_dataset(f, "events/t")[0], 0);
}

TEST(Hdf5, ChunkedReadEqualsWholeRead) {
  TempDir dir;
  const EventBuffer ev = random_events(100000, 1280, 720, 14, true);
  write_events(dir.file("c.h5"), ev);
  const EventBuffer whole = read_events(dir.file("c.h5"));
  auto r = open_reader(dir.file("c.h5"));
  EventBuffer all, chunk;
  size_t chunks = 0;
  while (r->read_chunk(chunk, 777)) {
    EXPECT_LE(chunk.size(), 777u);
    EXPECT_GT(chunk.size(), 0u);
    EXPECT_EQ(chunk.geometry, (Geometry{1280, 720}));
    all.append(chunk);
    ++chunks;
  }
  EXPECT_TRUE(chunk.empty());
  EXPECT_FALSE(r->read_chunk(chunk, 777));
  EXPECT_EQ(chunks, (ev.size() + 776) / 777);
  expect_same_events(all, whole, true);
  expect_same_events(all, ev, true);
}

TEST(Hdf5, StreamingWriterAppendsChunks) {
  TempDir dir;
  const EventBuffer ev = random_events(70000, 640, 480, 15, true);
  const std::string path = dir.file("s.h5");
  {
    auto w = open_writer(path, ev.geometry);
    EventBuffer first = ev.slice(0, 10000), last = ev.slice(50000, ev.size());
    first.label.clear();  // unlabelled, then labelled, then unlabelled again
    last.label.clear();
    w->write(first);
    w->write(EventBuffer{});
    w->write(ev.slice(10000, 50000));
    w->write(last);
    EXPECT_FALSE(std::filesystem::exists(path)) << "output must appear only at close()";
    w->close();
  }
  const EventBuffer back = read_events(path);
  expect_same_events(back, ev);
  ASSERT_TRUE(back.has_labels());
  for (size_t i = 0; i < ev.size(); ++i) {
    const int8_t want = (i >= 10000 && i < 50000) ? ev.label[i] : int8_t(kLabelUnknown);
    ASSERT_EQ(back.label[i], want) << "event " << i;
  }
}

TEST(Hdf5, FileLayoutAndMsToIdx) {
  TempDir dir;
  EventBuffer ev = random_events(60000, 640, 480, 16);
  // A gap of several empty milliseconds and events exactly on millisecond boundaries.
  for (size_t i = 30000; i < ev.size(); ++i) ev.t[i] += 7000;
  ev.t[30000] = ev.t[29999] + (1000 - (ev.t[29999] - ev.t[0]) % 1000) + 5000;
  for (size_t i = 30001; i < ev.size(); ++i) ev.t[i] = std::max(ev.t[i], ev.t[30000]);
  ASSERT_TRUE(ev.is_time_sorted());
  const std::string path = dir.file("layout.h5");
  write_events(path, ev);

  quiet_hdf5();
  Id f(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  // dtypes of the DSEC layout
  for (auto [name, size, sign] : {std::tuple{"events/x", 2, H5T_SGN_NONE},
                                  {"events/y", 2, H5T_SGN_NONE},
                                  {"events/t", 4, H5T_SGN_NONE},
                                  {"events/p", 1, H5T_SGN_NONE},
                                  {"t_offset", 8, H5T_SGN_2},
                                  {"ms_to_idx", 8, H5T_SGN_NONE}}) {
    Id ds(H5Dopen2(f, name, H5P_DEFAULT), H5Dclose);
    Id type(H5Dget_type(ds), H5Tclose);
    EXPECT_EQ(H5Tget_class(type), H5T_INTEGER) << name;
    EXPECT_EQ(H5Tget_size(type), size_t(size)) << name;
    EXPECT_EQ(H5Tget_sign(type), sign) << name;
  }
  {  // chunked, extendible, shuffle + deflate
    Id ds(H5Dopen2(f, "events/t", H5P_DEFAULT), H5Dclose);
    Id dcpl(H5Dget_create_plist(ds), H5Pclose);
    EXPECT_EQ(H5Pget_layout(dcpl), H5D_CHUNKED);
    std::vector<H5Z_filter_t> filters;
    for (int i = 0; i < H5Pget_nfilters(dcpl); ++i)
      filters.push_back(
          H5Pget_filter2(dcpl, unsigned(i), nullptr, nullptr, nullptr, 0, nullptr, nullptr));
    EXPECT_EQ(filters, (std::vector<H5Z_filter_t>{H5Z_FILTER_SHUFFLE, H5Z_FILTER_DEFLATE}));
    Id space(H5Dget_space(ds), H5Sclose);
    hsize_t dims = 0, maxdims = 0;
    H5Sget_simple_extent_dims(space, &dims, &maxdims);
    EXPECT_EQ(dims, ev.size());
    EXPECT_EQ(maxdims, H5S_UNLIMITED);
  }
  for (auto [name, want] : {std::pair{"width", 640}, {"height", 480}}) {
    Id a(H5Aopen(f, name, H5P_DEFAULT), H5Aclose);
    int v = 0;
    EXPECT_GE(H5Aread(a, H5T_NATIVE_INT, &v), 0);
    EXPECT_EQ(v, want) << name;
  }

  const auto t = read_dataset(f, "events/t");
  const auto off = read_dataset(f, "t_offset");
  const auto idx = read_dataset(f, "ms_to_idx");
  ASSERT_EQ(t.size(), ev.size());
  ASSERT_EQ(off.size(), 1u);
  EXPECT_EQ(off[0], ev.t[0]);
  for (size_t i = 0; i < t.size(); ++i) ASSERT_EQ(t[i] + off[0], ev.t[i]) << "event " << i;
  ASSERT_EQ(idx.size(), size_t(t.back() / 1000 + 1));
  EXPECT_EQ(idx[0], 0);
  for (size_t ms = 0; ms < idx.size(); ++ms) {
    const int64_t i = idx[ms];
    ASSERT_GE(i, 0);
    ASSERT_LT(size_t(i), t.size());
    ASSERT_GE(t[size_t(i)], int64_t(ms) * 1000) << "ms " << ms;
    if (i > 0) {
      ASSERT_LT(t[size_t(i) - 1], int64_t(ms) * 1000) << "ms " << ms;
    }
    if (ms > 0) {
      ASSERT_GE(idx[ms], idx[ms - 1]);
    }
  }
}

TEST(Hdf5, EmptyFile) {
  TempDir dir;
  EventBuffer ev;
  ev.geometry = {320, 240};
  write_events(dir.file("empty.h5"), ev);
  const EventBuffer back = read_events(dir.file("empty.h5"));
  EXPECT_TRUE(back.empty());
  EXPECT_EQ(back.geometry, (Geometry{320, 240}));
  Id f(H5Fopen(dir.file("empty.h5").c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  EXPECT_TRUE(read_dataset(f, "ms_to_idx").empty());
  EXPECT_EQ(read_dataset(f, "t_offset"), std::vector<int64_t>{0});
}

TEST(Hdf5, ReadsHandBuiltDsecFile) {
  TempDir dir;
  const EventBuffer ev = random_events(3000, 640, 480, 17);
  const std::string path = dir.file("dsec.h5");
  build_dsec(path, ev, ev.t[0] - 123);
  auto r = open_reader(path);
  EXPECT_FALSE(r->info().geometry.known());  // DSEC files carry no geometry
  const EventBuffer back = read_events(path);
  expect_same_events(back, ev);
  EXPECT_EQ(back.geometry, back.geometry_or_extent());

  ReadOptions o;
  o.geometry = {640, 480};
  EXPECT_EQ(read_events(path, o).geometry, (Geometry{640, 480}));
  o.geometry = {100, 100};
  const std::string err = read_error(path, o);
  EXPECT_TRUE(has(err, "outside the 100x100")) << err;
  EXPECT_TRUE(has(err, "event ")) << err;
}

TEST(Hdf5, LenientDtypes) {
  TempDir dir;
  const std::string path = dir.file("wide.h5");
  build_file(path, [](hid_t f) {
    put_dataset(f, "events/x", H5T_STD_I64LE, {0, 5, 9});
    put_dataset(f, "events/y", H5T_STD_U8LE, {1, 2, 3});
    put_dataset(f, "events/t", H5T_STD_U64LE, {10, 20, 5000000000});
    put_dataset(f, "events/p", H5T_STD_I8LE, {-1, 1, -1});
    put_dataset(f, "events/label", H5T_STD_I32LE, {1, 0, -1});
    put_attribute(f, "width", 10);
    put_attribute(f, "height", 4);
    // no t_offset: times are absolute
  });
  const EventBuffer ev = read_events(path);
  EXPECT_EQ(ev.geometry, (Geometry{10, 4}));
  EXPECT_EQ(ev.x, (std::vector<uint16_t>{0, 5, 9}));
  EXPECT_EQ(ev.y, (std::vector<uint16_t>{1, 2, 3}));
  EXPECT_EQ(ev.t, (std::vector<int64_t>{10, 20, 5000000000}));
  EXPECT_EQ(ev.p, (std::vector<uint8_t>{0, 1, 0}));
  EXPECT_EQ(ev.label, (std::vector<int8_t>{1, 0, -1}));
}

TEST(Hdf5, BadValuesNameTheElement) {
  TempDir dir;
  build_file(dir.file("p.h5"), [](hid_t f) {
    put_dataset(f, "events/x", H5T_STD_U16LE, {0, 1, 2});
    put_dataset(f, "events/y", H5T_STD_U16LE, {0, 1, 2});
    put_dataset(f, "events/t", H5T_STD_U32LE, {0, 1, 2});
    put_dataset(f, "events/p", H5T_STD_U8LE, {0, 1, 2});
  });
  std::string err = read_error(dir.file("p.h5"));
  EXPECT_TRUE(has(err, "events/p") && has(err, "element 2") && has(err, "polarity 2")) << err;

  build_file(dir.file("x.h5"), [](hid_t f) {
    put_dataset(f, "events/x", H5T_STD_I32LE, {0, -4});
    put_dataset(f, "events/y", H5T_STD_U16LE, {0, 1});
    put_dataset(f, "events/t", H5T_STD_U32LE, {0, 1});
    put_dataset(f, "events/p", H5T_STD_U8LE, {0, 1});
  });
  err = read_error(dir.file("x.h5"));
  EXPECT_TRUE(has(err, "events/x") && has(err, "element 1")) << err;
}

TEST(Hdf5, MissingDatasetIsAFormatError) {
  TempDir dir;
  build_file(dir.file("nop.h5"), [](hid_t f) {
    put_dataset(f, "events/x", H5T_STD_U16LE, {1, 2});
    put_dataset(f, "events/y", H5T_STD_U16LE, {1, 2});
    put_dataset(f, "events/t", H5T_STD_U32LE, {1, 2});
  });
  std::string err = read_error(dir.file("nop.h5"));
  EXPECT_TRUE(has(err, "nop.h5") && has(err, "dataset events/p") && has(err, "missing")) << err;

  quiet_hdf5();
  {
    Id f(H5Fcreate(dir.file("nogroup.h5").c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT),
         H5Fclose);
    put_dataset(f, "x", H5T_STD_U16LE, {1});
  }
  err = read_error(dir.file("nogroup.h5"));
  EXPECT_TRUE(has(err, "events") && has(err, "missing")) << err;
}

TEST(Hdf5, MismatchedLengthsAreAFormatError) {
  TempDir dir;
  build_file(dir.file("len.h5"), [](hid_t f) {
    put_dataset(f, "events/x", H5T_STD_U16LE, {1, 2, 3});
    put_dataset(f, "events/y", H5T_STD_U16LE, {1, 2});
    put_dataset(f, "events/t", H5T_STD_U32LE, {1, 2, 3});
    put_dataset(f, "events/p", H5T_STD_U8LE, {1, 0, 1});
  });
  const std::string err = read_error(dir.file("len.h5"));
  EXPECT_TRUE(has(err, "dataset events/y") && has(err, "2 elements") && has(err, "3")) << err;
}

TEST(Hdf5, WrongShapeOrTypeIsAFormatError) {
  TempDir dir;
  build_file(dir.file("2d.h5"), [](hid_t f) {
    put_dataset(f, "events/x", H5T_STD_U16LE, {1, 2});
    put_dataset(f, "events/y", H5T_STD_U16LE, {1, 2});
    const hsize_t dims[2] = {2, 1};
    Id space(H5Screate_simple(2, dims, nullptr), H5Sclose);
    Id ds(H5Dcreate2(f, "events/t", H5T_STD_U32LE, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
          H5Dclose);
    put_dataset(f, "events/p", H5T_STD_U8LE, {1, 0});
  });
  std::string err = read_error(dir.file("2d.h5"));
  EXPECT_TRUE(has(err, "dataset events/t") && has(err, "1-d")) << err;

  build_file(dir.file("float.h5"), [](hid_t f) {
    put_dataset(f, "events/x", H5T_IEEE_F32LE, {1, 2});
    put_dataset(f, "events/y", H5T_STD_U16LE, {1, 2});
    put_dataset(f, "events/t", H5T_STD_U32LE, {1, 2});
    put_dataset(f, "events/p", H5T_STD_U8LE, {1, 0});
  });
  err = read_error(dir.file("float.h5"));
  EXPECT_TRUE(has(err, "dataset events/x") && has(err, "floating-point")) << err;

  quiet_hdf5();
  {
    Id f(H5Fcreate(dir.file("group.h5").c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT),
         H5Fclose);
    Id g(H5Gcreate2(f, "events", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
    Id x(H5Gcreate2(f, "events/x", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
  }
  err = read_error(dir.file("group.h5"));
  EXPECT_TRUE(has(err, "dataset events/x") && has(err, "not a dataset")) << err;
}

namespace {
// A test-only filter (ids 256..511 are reserved for testing) that XORs the bytes: registered
// while writing, unregistered before reading to play the part of a missing Blosc plugin.
constexpr H5Z_filter_t kTestFilter = 305;
size_t xor_filter(unsigned, size_t, const unsigned[], size_t nbytes, size_t*, void** buf) {
  auto* b = static_cast<unsigned char*>(*buf);
  for (size_t i = 0; i < nbytes; ++i) b[i] ^= 0x5A;
  return nbytes;
}

constexpr H5Z_filter_t kBlosc = 32001;
const char* const kDebianBloscPlugin =
    "/usr/lib/x86_64-linux-gnu/hdf5/serial/plugins/libH5Zblosc.so";

/// Chunks of `chunk` elements through Blosc (zstd, bit shuffle, level 1, as the DSEC maintainers
/// describe their files; cd_values as hdf5-blosc's set_local fills them).
std::function<void(hid_t)> blosc_chunks(hsize_t chunk, unsigned typesize) {
  return [=](hid_t dcpl) {
    H5Pset_chunk(dcpl, 1, &chunk);
    const unsigned cd[7] = {2, 2, typesize, unsigned(chunk) * typesize, 1, 2, 5};
    H5Pset_filter(dcpl, kBlosc, H5Z_FLAG_OPTIONAL, 7, cd);
  };
}

/// The stored (compressed) bytes of chunk 0 of `name`.
std::vector<char> raw_chunk(const std::string& path, const char* name) {
  Id f(H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
  Id ds(H5Dopen2(f, name, H5P_DEFAULT), H5Dclose);
  const hsize_t offset = 0;
  hsize_t bytes = 0;
  EXPECT_GE(H5Dget_chunk_storage_size(ds, &offset, &bytes), 0);
  std::vector<char> raw(bytes);
  uint32_t mask = 0;
  EXPECT_GE(H5Dread_chunk(ds, H5P_DEFAULT, &offset, &mask, raw.data()), 0);
  return raw;
}

/// `ev` in the DSEC layout, every dataset in Blosc chunks of `chunk` elements.
void write_blosc_dsec(const std::string& path, const EventBuffer& ev, hsize_t chunk) {
  const int64_t t_offset = ev.t[0];
  build_file(path, [&](hid_t f) {
    std::vector<int64_t> t;
    for (int64_t v : ev.t) t.push_back(v - t_offset);
    put_dataset(f, "events/x", H5T_STD_U16LE, as_i64(ev.x), blosc_chunks(chunk, 2));
    put_dataset(f, "events/y", H5T_STD_U16LE, as_i64(ev.y), blosc_chunks(chunk, 2));
    put_dataset(f, "events/t", H5T_STD_U32LE, t, blosc_chunks(chunk, 4));
    put_dataset(f, "events/p", H5T_STD_U8LE, as_i64(ev.p), blosc_chunks(chunk, 1));
    put_scalar_i64(f, "t_offset", t_offset);
  });
}
}  // namespace

// Real DSEC files: every dataset chunked and Blosc-compressed. Written by the HDF5 C API through
// Debian's plugin (the reference hdf5-blosc filter) where it is installed, as setup.sh does, and
// read through premamba's filter, which is registered in its place.
TEST(Hdf5, ReadsBloscCompressedDsecFile) {
  TempDir dir;
  quiet_hdf5();
  const bool plugin = std::filesystem::exists(kDebianBloscPlugin) &&
                      !std::getenv("HDF5_PLUGIN_PATH") && !std::getenv("HDF5_PLUGIN_PRELOAD");
  if (plugin && H5Zfilter_avail(kBlosc) > 0) H5Zunregister(kBlosc);  // write with the plugin
  H5Eclear2(H5E_DEFAULT);
  const EventBuffer ev = random_events(50000, 640, 480, 21);
  write_blosc_dsec(dir.file("dsec.h5"), ev, 4096);
  {  // the datasets really carry filter 32001, written by the plugin where there is one
    Id f(H5Fopen(dir.file("dsec.h5").c_str(), H5F_ACC_RDONLY, H5P_DEFAULT), H5Fclose);
    Id ds(H5Dopen2(f, "events/t", H5P_DEFAULT), H5Dclose);
    Id dcpl(H5Dget_create_plist(ds), H5Pclose);
    ASSERT_EQ(H5Pget_nfilters(dcpl), 1);
    unsigned flags = 0, cd[8];
    size_t n = 8;
    char name[64];
    EXPECT_EQ(H5Pget_filter2(dcpl, 0, &flags, &n, cd, sizeof name, name, nullptr), kBlosc);
    if (plugin) {
      EXPECT_STREQ(name, "blosc");
    }
    EXPECT_EQ(H5Dget_storage_size(ds) < ev.size() * 4, true) << "not compressed";
  }
  ASSERT_TRUE(io::register_blosc_filter());
  const EventBuffer back = read_events(dir.file("dsec.h5"), {Format::Auto, {640, 480}});
  expect_same_events(back, ev);
  // premamba's filter also decodes what it wrote.
  write_blosc_dsec(dir.file("own.h5"), ev, 1000);
  expect_same_events(read_events(dir.file("own.h5"), {Format::Auto, {640, 480}}), ev);
}

// A chunk is data from the file: a Blosc header cut short, one claiming more bytes than the chunk
// stores, or a valid Blosc buffer of the wrong decompressed size (HDF5 copies a whole chunk out of
// whatever the filter returns, so Debian's plugin, which trusts the header, reads past its
// buffer) is a FormatError naming the dataset; the same file with a good chunk reads.
TEST(Hdf5, CorruptBloscChunksAreFormatErrors) {
  TempDir dir;
  quiet_hdf5();
  ASSERT_TRUE(io::register_blosc_filter());
  const hsize_t n = 4096;
  std::vector<int64_t> t(n), small(10, 7);
  for (hsize_t i = 0; i < n; ++i) t[i] = int64_t(i * 3);
  // Compressed chunks to take apart: the whole t column, and a 10-element buffer.
  build_file(dir.file("parts.h5"), [&](hid_t f) {
    put_dataset(f, "events/t", H5T_STD_U32LE, t, blosc_chunks(n, 4));
    put_dataset(f, "events/small", H5T_STD_U32LE, small, blosc_chunks(10, 4));
  });
  const std::vector<char> good = raw_chunk(dir.file("parts.h5"), "events/t");
  const std::vector<char> ten = raw_chunk(dir.file("parts.h5"), "events/small");
  ASSERT_GT(good.size(), 16u);
  const std::vector<std::pair<std::string, std::vector<char>>> cases = {
      {"good", good},
      {"header cut short", std::vector<char>(good.begin(), good.begin() + 8)},
      {"fewer bytes than the header says", std::vector<char>(good.begin(), good.end() - 4)},
      {"40 bytes for a 16384-byte chunk", ten},
  };
  for (const auto& [what, chunk] : cases) {
    SCOPED_TRACE(what);
    const std::string path = dir.file("corrupt.h5");
    build_file(path, [&](hid_t f) {
      std::vector<int64_t> zeros(n, 0);
      put_dataset(f, "events/x", H5T_STD_U16LE, zeros, blosc_chunks(n, 2));
      put_dataset(f, "events/y", H5T_STD_U16LE, zeros, blosc_chunks(n, 2));
      put_dataset(f, "events/p", H5T_STD_U8LE, zeros, blosc_chunks(n, 1));
      Id space(H5Screate_simple(1, &n, nullptr), H5Sclose);
      Id dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
      blosc_chunks(n, 4)(dcpl);
      Id ds(H5Dcreate2(f, "events/t", H5T_STD_U32LE, space, H5P_DEFAULT, dcpl, H5P_DEFAULT),
            H5Dclose);
      const hsize_t offset = 0;
      ASSERT_GE(H5Dwrite_chunk(ds, H5P_DEFAULT, 0, &offset, chunk.size(), chunk.data()), 0);
    });
    if (what == "good") {
      const EventBuffer ev = read_events(path, {Format::Auto, {640, 480}});
      ASSERT_EQ(ev.size(), n);
      EXPECT_EQ(ev.t[n - 1], t[n - 1]);
      continue;
    }
    const std::string err = read_error(path);
    EXPECT_TRUE(has(err, "dataset events/t") && has(err, "cannot read elements")) << err;
  }
}

// OpenEB's HDF5 event files (one compound table CD/events, ECF-compressed) are named as such,
// not reported as a DSEC file missing its events group.
TEST(Hdf5, MetavisionHdf5FilesAreRecognisedAndRefusedByName) {
  TempDir dir;
  quiet_hdf5();
  for (const bool ecf : {true, false}) {
    const std::string path = dir.file(ecf ? "ecf.hdf5" : "plain.hdf5");
    build_file(path, [&](hid_t f) {
      struct Cd {
        uint16_t x, y;
        int16_t p;
        int64_t t;
      };
      Id type(H5Tcreate(H5T_COMPOUND, sizeof(Cd)), H5Tclose);
      H5Tinsert(type, "x", HOFFSET(Cd, x), H5T_NATIVE_UINT16);
      H5Tinsert(type, "y", HOFFSET(Cd, y), H5T_NATIVE_UINT16);
      H5Tinsert(type, "p", HOFFSET(Cd, p), H5T_NATIVE_INT16);
      H5Tinsert(type, "t", HOFFSET(Cd, t), H5T_NATIVE_INT64);
      Id group(H5Gcreate2(f, "CD", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Gclose);
      const hsize_t n = 4, chunk = 4;
      Id space(H5Screate_simple(1, &n, nullptr), H5Sclose);
      Id dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
      H5Pset_chunk(dcpl, 1, &chunk);
      // ECF (36559) is not available here: as an optional filter it is recorded, not applied.
      if (ecf) {
        ASSERT_GE(H5Pset_filter(dcpl, 36559, H5Z_FLAG_OPTIONAL, 0, nullptr), 0);
      }
      Id ds(H5Dcreate2(group, "events", type, space, H5P_DEFAULT, dcpl, H5P_DEFAULT), H5Dclose);
      const Cd rows[4] = {{1, 2, 1, 10}, {3, 4, 0, 20}, {5, 6, 1, 30}, {7, 8, 0, 40}};
      ASSERT_GE(H5Dwrite(ds, type, H5S_ALL, H5S_ALL, H5P_DEFAULT, rows), 0);
    });
    const std::string err = read_error(path);
    EXPECT_TRUE(has(err, "dataset CD/events")) << err;
    EXPECT_TRUE(has(err, "Metavision (OpenEB) HDF5")) << err;
    EXPECT_EQ(has(err, "ECF codec (HDF5 filter 36559)"), ecf) << err;
    EXPECT_TRUE(has(err, "DSEC layout")) << err;
  }
}

TEST(Hdf5, UnavailableFilterNamesTheFilterAndPluginPath) {
  TempDir dir;
  quiet_hdf5();
  const H5Z_class2_t cls = {H5Z_CLASS_T_VERS,    kTestFilter, 1,       1,
                            "premamba-test-xor", nullptr,     nullptr, xor_filter};
  ASSERT_GE(H5Zregister(&cls), 0);
  const auto with_filter = [](hid_t dcpl) {
    const hsize_t chunk = 16;
    H5Pset_chunk(dcpl, 1, &chunk);
    H5Pset_filter(dcpl, kTestFilter, H5Z_FLAG_MANDATORY, 0, nullptr);
  };
  build_file(dir.file("filtered.h5"), [&](hid_t f) {
    std::vector<int64_t> v(100, 1);
    put_dataset(f, "events/x", H5T_STD_U16LE, v, with_filter);
    put_dataset(f, "events/y", H5T_STD_U16LE, v, with_filter);
    put_dataset(f, "events/t", H5T_STD_U32LE, v, with_filter);
    put_dataset(f, "events/p", H5T_STD_U8LE, v, with_filter);
  });
  // While the filter is there the file reads fine.
  EXPECT_EQ(read_events(dir.file("filtered.h5")).size(), 100u);
  ASSERT_GE(H5Zunregister(kTestFilter), 0);
  ASSERT_LE(H5Zfilter_avail(kTestFilter), 0);
  const std::string err = read_error(dir.file("filtered.h5"));
  EXPECT_TRUE(has(err, "filtered.h5")) << err;
  EXPECT_TRUE(has(err, "dataset events/x")) << err;
  EXPECT_TRUE(has(err, "filter 305")) << err;
  EXPECT_TRUE(has(err, "HDF5_PLUGIN_PATH")) << err;
}

// Found by the HDF5 fuzz target: a 26 KB file whose t_offset claimed a 4 GB integer type made
// libhdf5 allocate 4.3 GB before refusing it. Integer types are 1..8 bytes and chunks at most
// 256 MiB, checked before anything is read.
TEST(Hdf5, HugeTypesAndChunksAreRefusedBeforeLibhdf5AllocatesThem) {
  TempDir dir;
  quiet_hdf5();
  const std::vector<int64_t> v(10, 1);
  build_file(dir.file("wide.h5"), [&](hid_t f) {
    for (const char* n : {"events/x", "events/y", "events/t", "events/p"})
      put_dataset(f, n, H5T_STD_U16LE, v);
    Id wide(H5Tcopy(H5T_STD_I64LE), H5Tclose);
    ASSERT_GE(H5Tset_size(wide, 16), 0);  // a 128-bit integer
    Id space(H5Screate(H5S_SCALAR), H5Sclose);
    Id ds(H5Dcreate2(f, "t_offset", wide, space, H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT), H5Dclose);
  });
  std::string err = read_error(dir.file("wide.h5"));
  EXPECT_TRUE(has(err, "dataset t_offset")) << err;
  EXPECT_TRUE(has(err, "16-byte integer type")) << err;
  build_file(dir.file("chunk.h5"), [&](hid_t f) {
    for (const char* n : {"events/x", "events/y", "events/t"}) put_dataset(f, n, H5T_STD_U16LE, {});
    const hsize_t zero = 0, unlimited = H5S_UNLIMITED, chunk = hsize_t(1) << 29;  // 512 MiB
    Id space(H5Screate_simple(1, &zero, &unlimited), H5Sclose);
    Id dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
    H5Pset_chunk(dcpl, 1, &chunk);
    Id ds(H5Dcreate2(f, "events/p", H5T_STD_U8LE, space, H5P_DEFAULT, dcpl, H5P_DEFAULT), H5Dclose);
  });
  err = read_error(dir.file("chunk.h5"));
  EXPECT_TRUE(has(err, "dataset events/p")) << err;
  EXPECT_TRUE(has(err, "chunks of 536870912 elements")) << err;
}

TEST(Hdf5, FailedWriteLeavesNoFileOrTemporary) {
  TempDir dir;
  EventBuffer ev = random_events(1000, 640, 480, 18);
  ev.t.back() = ev.t[0] + (int64_t(1) << 32);  // beyond uint32 microseconds after t_offset
  EXPECT_THROW(write_events(dir.file("span.h5"), ev), std::invalid_argument);
  EXPECT_TRUE(std::filesystem::is_empty(dir.path())) << "temporary or partial output left behind";

  ev.t.back() = ev.t[0] + int64_t(UINT32_MAX);  // the largest span that fits
  write_events(dir.file("span.h5"), ev);
  expect_same_events(read_events(dir.file("span.h5")), ev);
  std::filesystem::remove(dir.file("span.h5"));

  {  // a writer dropped without close() (an exception on the way) removes its temporary
    auto w = open_writer(dir.file("dropped.h5"), ev.geometry);
    w->write(ev.slice(0, 500));
    EXPECT_FALSE(std::filesystem::is_empty(dir.path()));
  }
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));

  EventBuffer outside = random_events(10, 640, 480, 19);
  outside.x[3] = 700;
  auto w = open_writer(dir.file("geom.h5"), {640, 480});
  EXPECT_THROW(w->write(outside), std::invalid_argument);
  w.reset();
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));

  EXPECT_THROW(open_writer(dir.file("no/such/dir/x.h5"), {640, 480}), IoError);
}

TEST(Hdf5, TruncatedFileIsAnErrorNotACrash) {
  TempDir dir;
  const EventBuffer ev = random_events(50000, 640, 480, 20, true);
  write_events(dir.file("full.h5"), ev);
  const auto size = std::filesystem::file_size(dir.file("full.h5"));
  for (uintmax_t keep :
       {uintmax_t(0), uintmax_t(7), uintmax_t(100), uintmax_t(2048), size / 2, size - 1}) {
    const std::string cut = dir.file("cut" + std::to_string(keep) + ".h5");
    std::filesystem::copy_file(dir.file("full.h5"), cut);
    std::filesystem::resize_file(cut, keep);
    bool threw = false;
    try {
      ReadOptions o;
      o.format = Format::Hdf5;
      read_events(cut, o);
    } catch (const FormatError& e) {
      threw = true;
      EXPECT_TRUE(has(e.what(), cut)) << e.what();
    } catch (const IoError& e) {
      threw = true;
    }
    EXPECT_TRUE(threw) << "kept " << keep << " of " << size << " bytes";
  }
  try {
    read_events(dir.file("missing.h5"));
    ADD_FAILURE() << "expected an error";
  } catch (const IoError&) {
  } catch (const FormatError&) {
  }
}
