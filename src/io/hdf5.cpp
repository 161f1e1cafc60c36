// HDF5 in the DSEC layout (events.h5): datasets events/x (uint16), events/y (uint16), events/t
// (uint32, microseconds relative to t_offset), events/p (uint8, 0/1), a scalar int64 t_offset at
// the root (absolute time = t + t_offset) and ms_to_idx (uint64) at the root, where
// ms_to_idx[ms] is the first event with t >= ms * 1000. Optional events/label (int8, -1/0/1).
// DSEC files carry no geometry; our writer adds root attributes "width" and "height".
//
// The reader streams hyperslabs of each dataset and accepts any integer dtype (p as 0/1 or -1/+1).
// Real DSEC files are compressed with Blosc (filter 32001): premamba registers its own Blosc
// filter (hdf5_blosc.cpp); any other unavailable filter is reported as such, with a hint at
// HDF5_PLUGIN_PATH. The writer creates chunked,
// extendible datasets (shuffle + deflate 4) under a temporary name and renames at close().
#include <hdf5.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <stdexcept>

#include "io_internal.hpp"
#include "premamba/atomic_file.hpp"

namespace premamba::io {
namespace {

constexpr hsize_t kChunkElements = hsize_t(1) << 16;  // elements per HDF5 chunk in our files
constexpr int kDeflateLevel = 4;
constexpr size_t kChunkCacheBytes = size_t(16) << 20;  // per dataset, for sequential hyperslabs

// --- HDF5 plumbing -------------------------------------------------------------------------------

/// Owns one hid_t and closes it with the matching H5?close.
class H5Handle {
 public:
  using Closer = herr_t (*)(hid_t);
  H5Handle() = default;
  H5Handle(hid_t id, Closer closer) : id_(id), closer_(closer) {}
  ~H5Handle() { reset(); }
  H5Handle(const H5Handle&) = delete;
  H5Handle& operator=(const H5Handle&) = delete;
  H5Handle(H5Handle&& o) noexcept : id_(o.id_), closer_(o.closer_) { o.id_ = -1; }
  H5Handle& operator=(H5Handle&& o) noexcept {
    if (this != &o) {
      reset();
      id_ = o.id_;
      closer_ = o.closer_;
      o.id_ = -1;
    }
    return *this;
  }
  hid_t get() const { return id_; }
  bool valid() const { return id_ >= 0; }
  void reset() { (void)close(); }
  /// Closes now; returns the closer's status (negative on failure, e.g. a failed final flush).
  herr_t close() {
    herr_t r = 0;
    if (id_ >= 0 && closer_) r = closer_(id_);
    id_ = -1;
    return r;
  }

 private:
  hid_t id_ = -1;
  Closer closer_ = nullptr;
};

/// Turns off HDF5's printing of its error stack to stderr (we convert failures to exceptions).
void silence_hdf5_errors() {
  static const bool once = [] {
    H5Eset_auto2(H5E_DEFAULT, nullptr, nullptr);
    register_blosc_filter();  // real DSEC files are Blosc-compressed
    return true;
  }();
  (void)once;
}

herr_t innermost_error(unsigned n, const H5E_error2_t* e, void* data) {
  auto* out = static_cast<std::string*>(data);
  if (n == 0) {
    if (e->desc && *e->desc) *out = e->desc;
    char minor[256] = {};
    if (H5Eget_msg(e->min_num, nullptr, minor, sizeof minor) > 0 && *minor) {
      if (out->empty())
        *out = minor;
      else if (out->find(minor) == std::string::npos)
        *out += std::string(" (") + minor + ")";
    }
  }
  return 0;
}

/// The most specific message on HDF5's error stack (then clears it); "" if there is none.
std::string hdf5_error_text() {
  std::string s;
  H5Ewalk2(H5E_DEFAULT, H5E_WALK_UPWARD, innermost_error, &s);
  H5Eclear2(H5E_DEFAULT);
  return s;
}

std::string with_reason(const std::string& what) {
  const std::string r = hdf5_error_text();
  return r.empty() ? what : what + ": " + r;
}

/// File access properties shared by reader and writer: closing the file closes everything in it,
/// and file locking is skipped where the file system does not support it.
H5Handle make_fapl() {
  H5Handle fapl(H5Pcreate(H5P_FILE_ACCESS), H5Pclose);
  if (fapl.valid()) {
    H5Pset_fclose_degree(fapl.get(), H5F_CLOSE_STRONG);
    H5Pset_file_locking(fapl.get(), true, true);
  }
  return fapl;
}

std::string filter_label(H5Z_filter_t id, const char* stored_name) {
  std::string name;
  switch (id) {
    case H5Z_FILTER_DEFLATE: name = "deflate"; break;
    case H5Z_FILTER_SHUFFLE: name = "shuffle"; break;
    case H5Z_FILTER_FLETCHER32: name = "fletcher32"; break;
    case H5Z_FILTER_SZIP: name = "szip"; break;
    case H5Z_FILTER_NBIT: name = "nbit"; break;
    case H5Z_FILTER_SCALEOFFSET: name = "scaleoffset"; break;
    case 307: name = "bzip2"; break;
    case 32000: name = "LZF"; break;
    case 32001: name = "Blosc"; break;
    case 32004: name = "LZ4"; break;
    case 32008: name = "Bitshuffle"; break;
    case 32013: name = "zfp"; break;
    case 32015: name = "Zstandard"; break;
    case 32026: name = "Blosc2"; break;
    default: break;
  }
  if (name.empty() && stored_name && *stored_name) name = stored_name;
  return "filter " + std::to_string(id) + (name.empty() ? "" : " (" + name + ")");
}

// --- reader
// ---------------------------------------------------------------------------------------

/// One 1-d integer dataset read by hyperslabs.
struct Column {
  std::string name;  // "events/x"
  H5Handle ds;
  hsize_t length = 0;
  bool is_signed = false;
  size_t bytes = 0;            // size of the stored integer
  size_t chunk_bytes = 0;      // one stored chunk, decompressed (0: not chunked)
  std::string missing_filter;  // non-empty: a filter of the pipeline cannot be loaded
};

class Hdf5Reader final : public EventReader {
 public:
  Hdf5Reader(const std::string& path, const ReadOptions& o) : path_(path) {
    silence_hdf5_errors();
    struct stat st {};
    if (::stat(path.c_str(), &st) != 0)
      throw IoError(path + ": cannot open: " + std::strerror(errno));
    if (S_ISDIR(st.st_mode)) throw IoError(path + ": not a regular file");
    if (::access(path.c_str(), R_OK) != 0)
      throw IoError(path + ": cannot open: " + std::strerror(errno));

    const H5Handle fapl = make_fapl();
    file_ = H5Handle(H5Fopen(path.c_str(), H5F_ACC_RDONLY, fapl.get()), H5Fclose);
    if (!file_.valid()) throw FormatError(path, "", with_reason("not a readable HDF5 file"));

    info_.path = path;
    info_.format = Format::Hdf5;

    if (!exists("events/x") && exists("CD/events")) refuse_metavision_hdf5();
    if (!exists("events"))
      throw FormatError(path, "group events",
                        "missing (a DSEC events file has datasets events/x, events/y, events/t, "
                        "events/p)");
    x_ = open_column("events/x", true);
    y_ = open_column("events/y", true);
    t_ = open_column("events/t", true);
    p_ = open_column("events/p", true);
    label_ = open_column("events/label", false);
    n_ = x_.length;
    for (const Column* c : {&y_, &t_, &p_, &label_}) {
      if (!c->ds.valid() || c->length == n_) continue;
      throw FormatError(path, "dataset " + c->name,
                        "has " + std::to_string(c->length) + " elements, events/x has " +
                            std::to_string(n_) + " (expected equal lengths)");
    }
    info_.has_labels = label_.ds.valid();

    t_offset_ = read_t_offset();
    info_.metadata["t_offset"] = std::to_string(t_offset_);
    info_.metadata["events"] = std::to_string(n_);

    if (o.geometry.known()) {
      info_.geometry = o.geometry;
    } else {
      const int64_t w = read_int_attribute("width"), h = read_int_attribute("height");
      if (w > 0 && h > 0) info_.geometry = {int(w), int(h)};
    }
  }

  const StreamInfo& info() const override { return info_; }

  void decode(EventBuffer& out, size_t max_events) override {
    if (pos_ >= n_) return;
    const hsize_t k = std::min<hsize_t>(n_ - pos_, max_events);
    const size_t n = size_t(k);

    read_unsigned16(x_, k, out.x);
    read_unsigned16(y_, k, out.y);

    // t: any integer type; uint64 beyond int64 cannot be represented.
    out.t.resize(n);
    if (!t_.is_signed && t_.bytes == 8) {
      std::vector<uint64_t> u(n);
      read(t_, H5T_NATIVE_UINT64, k, u.data());
      for (size_t i = 0; i < n; ++i) {
        if (u[i] > uint64_t(INT64_MAX))
          throw FormatError(
              path_, element(t_, i),
              "time " + std::to_string(u[i]) + " does not fit a signed 64-bit microsecond");
        out.t[i] = int64_t(u[i]);
      }
    } else {
      read(t_, H5T_NATIVE_INT64, k, out.t.data());
    }
    for (size_t i = 0; i < n; ++i) {
      int64_t abs_t;
      if (__builtin_add_overflow(out.t[i], t_offset_, &abs_t))
        throw FormatError(path_, element(t_, i), "t + t_offset overflows 64 bits");
      out.t[i] = abs_t;
    }

    // p: 0/1, or -1/+1 (signed types).
    out.p.resize(n);
    if (!p_.is_signed && p_.bytes == 1) {
      read(p_, H5T_NATIVE_UINT8, k, out.p.data());
      for (size_t i = 0; i < n; ++i)
        if (out.p[i] > 1)
          throw FormatError(path_, element(p_, i),
                            "polarity " + std::to_string(out.p[i]) + ", expected 0/1 or -1/+1");
    } else {
      const auto v = read_int64(p_, k);
      for (size_t i = 0; i < n; ++i) {
        if (v[i] != 0 && v[i] != 1 && v[i] != -1)
          throw FormatError(path_, element(p_, i),
                            "polarity " + std::to_string(v[i]) + ", expected 0/1 or -1/+1");
        out.p[i] = v[i] > 0 ? 1 : 0;
      }
    }

    if (label_.ds.valid()) {
      const auto v = read_int64(label_, k);
      out.label.resize(n);
      for (size_t i = 0; i < n; ++i) {
        if (v[i] < -1 || v[i] > 1)
          throw FormatError(path_, element(label_, i),
                            "label " + std::to_string(v[i]) + ", expected -1, 0 or 1");
        out.label[i] = int8_t(v[i]);
      }
    }

    if (info_.geometry.known()) {
      const Geometry g = info_.geometry;
      for (size_t i = 0; i < n; ++i)
        if (out.x[i] >= g.width || out.y[i] >= g.height)
          throw FormatError(path_, "event " + std::to_string(pos_ + i),
                            "(x, y) = (" + std::to_string(out.x[i]) + ", " +
                                std::to_string(out.y[i]) + ") outside the " +
                                std::to_string(g.width) + "x" + std::to_string(g.height) +
                                " geometry (expected x < width, y < height; override with "
                                "--geometry WxH)");
    }
    pos_ += k;
  }

 private:
  bool exists(const char* name) const {
    // H5Lexists fails (negative) when an intermediate group is missing: that is "no" too.
    const htri_t r = H5Lexists(file_.get(), name, H5P_DEFAULT);
    if (r < 0) hdf5_error_text();
    return r > 0;
  }

  /// OpenEB writes its HDF5 event files as one compound table CD/events {x, y, p, t}, chunked
  /// and compressed with Prophesee's ECF codec (HDF5 filter 36559), for which Debian has no
  /// plugin. Say what the file is instead of "group events missing".
  [[noreturn]] void refuse_metavision_hdf5() const {
    constexpr H5Z_filter_t kEcfFilter = 36559;
    bool ecf = false;
    const H5Handle ds(H5Dopen2(file_.get(), "CD/events", H5P_DEFAULT), H5Dclose);
    const H5Handle dcpl(ds.valid() ? H5Dget_create_plist(ds.get()) : -1, H5Pclose);
    const int nf = dcpl.valid() ? H5Pget_nfilters(dcpl.get()) : 0;
    for (int i = 0; i < nf; ++i) {
      unsigned flags = 0, config = 0;
      size_t nelem = 0;
      if (H5Pget_filter2(dcpl.get(), unsigned(i), &flags, &nelem, nullptr, 0, nullptr, &config) ==
          kEcfFilter)
        ecf = true;
    }
    hdf5_error_text();  // clear the stack of the probes
    throw FormatError(
        path_, "dataset CD/events",
        std::string("a Metavision (OpenEB) HDF5 event file") +
            (ecf ? ", compressed with Prophesee's ECF codec (HDF5 filter 36559)" : "") +
            ": premamba reads the DSEC layout (events/x, events/y, events/t, events/p); convert "
            "this file with OpenEB (metavision_file_to_dat or metavision_file_to_csv) and read "
            "that");
  }

  /// Integers of 1..8 bytes only, and chunks of at most kMaxChunkBytes: libhdf5 allocates a
  /// whole element or chunk as the file describes it before it checks the file's bounds (a
  /// 26 KB fuzzed file whose scalar claimed 4 GB took 4.3 GB of memory to be refused).
  void check_integer_size(hid_t type, const std::string& where) const {
    const size_t b = H5Tget_size(type);
    if (b < 1 || b > 8)
      throw FormatError(path_, where,
                        "a " + std::to_string(b) + "-byte integer type (expected 1 to 8 bytes)");
  }
  static constexpr uint64_t kMaxChunkBytes = uint64_t(256) << 20;
  /// Returns the bytes of one chunk (0: not chunked).
  size_t check_chunk_size(hid_t dcpl, size_t element_bytes, const std::string& where) const {
    if (H5Pget_layout(dcpl) != H5D_CHUNKED) return 0;
    hsize_t dim = 0;
    if (H5Pget_chunk(dcpl, 1, &dim) != 1) return 0;  // rank checked by the caller
    if (dim == 0 || dim > kMaxChunkBytes / element_bytes)
      throw FormatError(path_, where,
                        "chunks of " + std::to_string(dim) + " elements (expected 1 to " +
                            std::to_string(kMaxChunkBytes / element_bytes) +
                            ", 256 MiB: a corrupt or hostile file)");
    return size_t(dim) * element_bytes;
  }

  std::string element(const Column& c, size_t i) const {
    return "dataset " + c.name + ", element " + std::to_string(pos_ + i);
  }

  Column open_column(const char* name, bool required) {
    Column c;
    c.name = name;
    const std::string where = "dataset " + c.name;
    if (!exists(name)) {
      if (!required) return c;
      throw FormatError(path_, where,
                        "missing (a DSEC events file has datasets events/x, events/y, events/t, "
                        "events/p)");
    }
    {
      const H5Handle obj(H5Oopen(file_.get(), name, H5P_DEFAULT), H5Oclose);
      if (!obj.valid()) throw FormatError(path_, where, with_reason("cannot open"));
      if (H5Iget_type(obj.get()) != H5I_DATASET)
        throw FormatError(path_, where, "is not a dataset (expected a 1-d integer array)");
    }
    const H5Handle dapl(H5Pcreate(H5P_DATASET_ACCESS), H5Pclose);
    if (dapl.valid()) H5Pset_chunk_cache(dapl.get(), 1009, kChunkCacheBytes, 1.0);
    c.ds = H5Handle(H5Dopen2(file_.get(), name, dapl.valid() ? dapl.get() : H5P_DEFAULT), H5Dclose);
    if (!c.ds.valid()) throw FormatError(path_, where, with_reason("cannot open"));

    const H5Handle space(H5Dget_space(c.ds.get()), H5Sclose);
    if (!space.valid()) throw FormatError(path_, where, with_reason("cannot read the dataspace"));
    const int rank = H5Sget_simple_extent_ndims(space.get());
    if (rank != 1)
      throw FormatError(path_, where,
                        "has " + std::to_string(rank) + " dimensions, expected a 1-d array");
    H5Sget_simple_extent_dims(space.get(), &c.length, nullptr);

    const H5Handle type(H5Dget_type(c.ds.get()), H5Tclose);
    if (!type.valid()) throw FormatError(path_, where, with_reason("cannot read the datatype"));
    H5T_class_t cls = H5Tget_class(type.get());
    H5Handle base;
    hid_t int_type = type.get();
    if (cls == H5T_ENUM) {  // h5py stores bool as an enum over int8
      base = H5Handle(H5Tget_super(type.get()), H5Tclose);
      int_type = base.get();
      cls = base.valid() ? H5Tget_class(int_type) : H5T_NO_CLASS;
    }
    if (cls != H5T_INTEGER)
      throw FormatError(path_, where,
                        std::string("has a ") + class_name(cls) + " datatype, expected integers");
    c.is_signed = H5Tget_sign(int_type) == H5T_SGN_2;
    c.bytes = H5Tget_size(int_type);
    check_integer_size(int_type, where);

    // Filters that cannot be loaded (Blosc in real DSEC files without its plugin).
    const H5Handle dcpl(H5Dget_create_plist(c.ds.get()), H5Pclose);
    if (dcpl.valid()) c.chunk_bytes = check_chunk_size(dcpl.get(), c.bytes, where);
    const int nf = dcpl.valid() ? H5Pget_nfilters(dcpl.get()) : 0;
    for (int i = 0; i < nf; ++i) {
      unsigned flags = 0, config = 0;
      size_t nelem = 0;
      char fname[128] = {};
      const H5Z_filter_t id = H5Pget_filter2(dcpl.get(), unsigned(i), &flags, &nelem, nullptr,
                                             sizeof fname, fname, &config);
      if (id < 0) continue;
      const htri_t avail = H5Zfilter_avail(id);
      if (avail <= 0) {
        hdf5_error_text();
        c.missing_filter = filter_label(id, fname);
        break;
      }
    }
    if (!c.missing_filter.empty() && c.length > 0) {
      // An optional filter may have been skipped when the file was written: probe one element.
      int64_t v;
      if (!read_raw(c, H5T_NATIVE_INT64, 0, 1, &v)) throw_missing_filter(c);
    }
    return c;
  }

  [[noreturn]] void throw_missing_filter(const Column& c) const {
    hdf5_error_text();
    throw FormatError(path_, "dataset " + c.name,
                      "compressed with HDF5 " + c.missing_filter +
                          ", which this HDF5 library cannot load; install the filter plugin (for "
                          "Blosc: hdf5plugin or hdf5-blosc) and set HDF5_PLUGIN_PATH to the "
                          "directory that holds it");
  }

  static const char* class_name(H5T_class_t c) {
    switch (c) {
      case H5T_FLOAT: return "floating-point";
      case H5T_STRING: return "string";
      case H5T_COMPOUND: return "compound";
      case H5T_ARRAY: return "array";
      case H5T_BITFIELD: return "bitfield";
      case H5T_OPAQUE: return "opaque";
      case H5T_REFERENCE: return "reference";
      case H5T_VLEN: return "variable-length";
      default: return "non-integer";
    }
  }

  /// Reads elements [start, start + k) of `c` converted to `mem_type`; false on failure.
  bool read_raw(const Column& c, hid_t mem_type, hsize_t start, hsize_t k, void* dst) const {
    const H5Handle fspace(H5Dget_space(c.ds.get()), H5Sclose);
    if (!fspace.valid()) return false;
    if (H5Sselect_hyperslab(fspace.get(), H5S_SELECT_SET, &start, nullptr, &k, nullptr) < 0)
      return false;
    const H5Handle mspace(H5Screate_simple(1, &k, nullptr), H5Sclose);
    if (!mspace.valid()) return false;
    const ExpectedBloscChunkBytes chunk_bytes(c.chunk_bytes);
    return H5Dread(c.ds.get(), mem_type, mspace.get(), fspace.get(), H5P_DEFAULT, dst) >= 0;
  }

  void read(const Column& c, hid_t mem_type, hsize_t k, void* dst) const {
    if (read_raw(c, mem_type, pos_, k, dst)) return;
    if (!c.missing_filter.empty()) throw_missing_filter(c);
    throw FormatError(path_, "dataset " + c.name,
                      with_reason("cannot read elements " + std::to_string(pos_) + ".." +
                                  std::to_string(pos_ + k - 1)));
  }

  /// Any integer column as int64 (uint64 values above INT64_MAX are an error).
  std::vector<int64_t> read_int64(const Column& c, hsize_t k) const {
    std::vector<int64_t> v(static_cast<size_t>(k));
    if (!c.is_signed && c.bytes == 8) {
      std::vector<uint64_t> u(static_cast<size_t>(k));
      read(c, H5T_NATIVE_UINT64, k, u.data());
      for (size_t i = 0; i < u.size(); ++i) {
        if (u[i] > uint64_t(INT64_MAX))
          throw FormatError(path_, element(c, i),
                            "value " + std::to_string(u[i]) + " out of range");
        v[i] = int64_t(u[i]);
      }
    } else {
      read(c, H5T_NATIVE_INT64, k, v.data());
    }
    return v;
  }

  void read_unsigned16(const Column& c, hsize_t k, std::vector<uint16_t>& out) const {
    out.resize(size_t(k));
    if (!c.is_signed && c.bytes <= 2) {  // uint8 / uint16 convert exactly
      read(c, H5T_NATIVE_UINT16, k, out.data());
      return;
    }
    const auto v = read_int64(c, k);
    for (size_t i = 0; i < v.size(); ++i) {
      if (v[i] < 0 || v[i] > 65535)
        throw FormatError(path_, element(c, i),
                          "coordinate " + std::to_string(v[i]) + " outside 0..65535");
      out[i] = uint16_t(v[i]);
    }
  }

  int64_t read_t_offset() {
    if (!exists("t_offset")) return 0;
    const std::string where = "dataset t_offset";
    const H5Handle ds(H5Dopen2(file_.get(), "t_offset", H5P_DEFAULT), H5Dclose);
    if (!ds.valid()) throw FormatError(path_, where, with_reason("cannot open"));
    const H5Handle type(H5Dget_type(ds.get()), H5Tclose);
    if (!type.valid() || H5Tget_class(type.get()) != H5T_INTEGER)
      throw FormatError(path_, where, "expected an integer scalar (microseconds)");
    check_integer_size(type.get(), where);
    const H5Handle space(H5Dget_space(ds.get()), H5Sclose);
    if (!space.valid() || H5Sget_simple_extent_npoints(space.get()) != 1)
      throw FormatError(path_, where, "expected a scalar (one integer)");
    int64_t v = 0;
    if (H5Dread(ds.get(), H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, &v) < 0)
      throw FormatError(path_, where, with_reason("cannot read"));
    return v;
  }

  /// Integer root attribute, or 0 when absent.
  int64_t read_int_attribute(const char* name) {
    const htri_t e = H5Aexists(file_.get(), name);
    if (e <= 0) {
      if (e < 0) hdf5_error_text();
      return 0;
    }
    const std::string where = std::string("attribute ") + name;
    const H5Handle a(H5Aopen(file_.get(), name, H5P_DEFAULT), H5Aclose);
    if (!a.valid()) throw FormatError(path_, where, with_reason("cannot open"));
    const H5Handle type(H5Aget_type(a.get()), H5Tclose);
    const H5Handle space(H5Aget_space(a.get()), H5Sclose);
    if (!type.valid() || H5Tget_class(type.get()) != H5T_INTEGER || !space.valid() ||
        H5Sget_simple_extent_npoints(space.get()) != 1)
      throw FormatError(path_, where, "expected one integer (pixels)");
    check_integer_size(type.get(), where);
    int64_t v = 0;
    if (H5Aread(a.get(), H5T_NATIVE_INT64, &v) < 0)
      throw FormatError(path_, where, with_reason("cannot read"));
    if (v < 0 || v > 65536)
      throw FormatError(path_, where, std::to_string(v) + " pixels, expected 1..65536");
    return v;
  }

  std::string path_;
  StreamInfo info_;
  H5Handle file_;
  Column x_, y_, t_, p_, label_;
  hsize_t n_ = 0, pos_ = 0;
  int64_t t_offset_ = 0;
};

// --- writer
// ---------------------------------------------------------------------------------------

class Hdf5Writer final : public EventWriter {
 public:
  Hdf5Writer(const std::string& path, const Geometry& g, const WriteOptions& o)
      : path_(path), g_(g), opt_(o) {
    silence_hdf5_errors();
    if (g.known() && (g.width > 65536 || g.height > 65536))
      throw std::invalid_argument(path + ": geometry too large for 16-bit coordinates");
    temp_ = temporary_path_for(path);
    const H5Handle fapl = make_fapl();
    errno = 0;
    file_ = H5Handle(H5Fcreate(temp_.c_str(), H5F_ACC_EXCL, H5P_DEFAULT, fapl.get()), H5Fclose);
    if (!file_.valid()) {
      const int e = errno;
      const std::string why = hdf5_error_text();
      forget_temporary(temp_);  // never created: only the signal handler's registry holds it
      throw IoError(path + ": cannot create output file: " + (e ? std::strerror(e) : why.c_str()));
    }
    created_ = true;
    try {
      group_ = H5Handle(H5Gcreate2(file_.get(), "events", H5P_DEFAULT, H5P_DEFAULT, H5P_DEFAULT),
                        H5Gclose);
      if (!group_.valid()) fail("cannot create group events");
      x_ = create_column("x", H5T_STD_U16LE, nullptr);
      y_ = create_column("y", H5T_STD_U16LE, nullptr);
      t_ = create_column("t", H5T_STD_U32LE, nullptr);
      p_ = create_column("p", H5T_STD_U8LE, nullptr);
    } catch (...) {
      discard();  // the destructor does not run for a throwing constructor
      throw;
    }
  }

  ~Hdf5Writer() override { discard(); }

  void write(const EventBuffer& ev) override {
    if (committed_) throw std::logic_error(path_ + ": write after close");
    if (broken_) throw IoError(path_ + ": an earlier HDF5 write failed");
    const size_t n = ev.size();
    if (n == 0) return;
    check(ev);

    const int64_t offset = have_first_ ? t_offset_ : ev.t[0];
    trel_.resize(n);
    for (size_t i = 0; i < n; ++i) {
      const int64_t t = ev.t[i];
      // t - offset can overflow int64: compare first, subtract as unsigned.
      if (t < offset || uint64_t(t) - uint64_t(offset) > uint64_t(UINT32_MAX))
        throw std::invalid_argument(
            path_ + ": event " + std::to_string(count_ + i) + " at t = " + std::to_string(t) +
            " us: HDF5 (DSEC) stores t as uint32 microseconds after the first event (t_offset = " +
            std::to_string(offset) + "), so times must lie in [t_offset, t_offset + 2^32 - 1]");
      trel_[i] = uint32_t(uint64_t(t) - uint64_t(offset));
    }
    t_offset_ = offset;
    have_first_ = true;

    const bool labels = opt_.write_labels && ev.has_labels();
    if (labels && !label_.valid()) {
      // First labelled chunk: the events before it read back as unknown (the fill value).
      const int8_t unknown = kLabelUnknown;
      label_ = create_column("label", H5T_STD_I8LE, &unknown);
      extend(label_, "label", count_);
    }

    broken_ = true;  // until this chunk is completely in the file
    append(x_, "x", H5T_NATIVE_UINT16, ev.x.data(), n);
    append(y_, "y", H5T_NATIVE_UINT16, ev.y.data(), n);
    append(t_, "t", H5T_NATIVE_UINT32, trel_.data(), n);
    append(p_, "p", H5T_NATIVE_UINT8, ev.p.data(), n);
    if (label_.valid()) {
      if (labels) {
        append(label_, "label", H5T_NATIVE_INT8, ev.label.data(), n);
      } else {
        const std::vector<int8_t> unknown(n, kLabelUnknown);
        append(label_, "label", H5T_NATIVE_INT8, unknown.data(), n);
      }
    }
    broken_ = false;

    // ms_to_idx[ms] = first event whose time (running maximum) reaches ms * 1000.
    for (size_t i = 0; i < n; ++i)
      while (next_ms_ * 1000 <= uint64_t(trel_[i])) {
        ms_to_idx_.push_back(count_ + i);
        ++next_ms_;
      }
    count_ += n;
  }

  void close() override {
    if (committed_) return;
    if (broken_) throw IoError(path_ + ": an earlier HDF5 write failed");

    // t_offset: scalar int64 at the root.
    {
      const H5Handle space(H5Screate(H5S_SCALAR), H5Sclose);
      const H5Handle ds(H5Dcreate2(file_.get(), "t_offset", H5T_STD_I64LE, space.get(), H5P_DEFAULT,
                                   H5P_DEFAULT, H5P_DEFAULT),
                        H5Dclose);
      const int64_t off = have_first_ ? t_offset_ : 0;
      if (!ds.valid() ||
          H5Dwrite(ds.get(), H5T_NATIVE_INT64, H5S_ALL, H5S_ALL, H5P_DEFAULT, &off) < 0)
        fail("cannot write t_offset");
    }
    // ms_to_idx: uint64 at the root, length floor(t_last / 1000) + 1 (0 for no events).
    {
      const hsize_t len = ms_to_idx_.size();
      const H5Handle space(H5Screate_simple(1, &len, nullptr), H5Sclose);
      H5Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
      if (len > 0) {
        const hsize_t chunk = std::min<hsize_t>(len, kChunkElements);
        H5Pset_chunk(dcpl.get(), 1, &chunk);
        add_filters(dcpl.get());
      }
      const H5Handle ds(H5Dcreate2(file_.get(), "ms_to_idx", H5T_STD_U64LE, space.get(),
                                   H5P_DEFAULT, dcpl.get(), H5P_DEFAULT),
                        H5Dclose);
      if (!ds.valid() || (len > 0 && H5Dwrite(ds.get(), H5T_NATIVE_UINT64, H5S_ALL, H5S_ALL,
                                              H5P_DEFAULT, ms_to_idx_.data()) < 0))
        fail("cannot write ms_to_idx");
    }
    if (g_.known()) {
      write_int_attribute("width", g_.width);
      write_int_attribute("height", g_.height);
    }

    release_datasets();
    if (H5Fflush(file_.get(), H5F_SCOPE_GLOBAL) < 0) fail("cannot flush");
    if (file_.close() < 0) fail("cannot close");
    created_ = false;  // from here on the temporary is moved or removed by move_into_place
    move_into_place(temp_, path_);
    committed_ = true;
  }

 private:
  /// Closes the datasets and the group (before the file itself can be closed).
  void release_datasets() {
    label_.reset();
    x_.reset();
    y_.reset();
    t_.reset();
    p_.reset();
    group_.reset();
  }
  /// Closes everything and removes the temporary unless the file was committed.
  void discard() {
    if (committed_) return;
    release_datasets();
    file_.reset();
    hdf5_error_text();
    if (created_) discard_temporary(temp_);
    created_ = false;
  }

  [[noreturn]] void fail(const std::string& what) {
    throw IoError(path_ + ": HDF5 write failed: " + with_reason(what));
  }

  void add_filters(hid_t dcpl) const {
    if (!opt_.compress) return;
    if (H5Zfilter_avail(H5Z_FILTER_SHUFFLE) > 0) H5Pset_shuffle(dcpl);
    if (H5Zfilter_avail(H5Z_FILTER_DEFLATE) > 0) H5Pset_deflate(dcpl, kDeflateLevel);
    hdf5_error_text();
  }

  /// Empty, extendible, chunked 1-d dataset events/<name>.
  H5Handle create_column(const char* name, hid_t file_type, const int8_t* fill) {
    const hsize_t zero = 0, unlimited = H5S_UNLIMITED;
    const H5Handle space(H5Screate_simple(1, &zero, &unlimited), H5Sclose);
    const H5Handle dcpl(H5Pcreate(H5P_DATASET_CREATE), H5Pclose);
    if (!space.valid() || !dcpl.valid() || H5Pset_chunk(dcpl.get(), 1, &kChunkElements) < 0)
      fail(std::string("cannot set up events/") + name);
    add_filters(dcpl.get());
    if (fill) H5Pset_fill_value(dcpl.get(), H5T_NATIVE_INT8, fill);
    H5Handle ds(H5Dcreate2(group_.get(), name, file_type, space.get(), H5P_DEFAULT, dcpl.get(),
                           H5P_DEFAULT),
                H5Dclose);
    if (!ds.valid()) fail(std::string("cannot create events/") + name);
    return ds;
  }

  void extend(const H5Handle& ds, const char* name, hsize_t size) {
    if (H5Dset_extent(ds.get(), &size) < 0) fail(std::string("cannot extend events/") + name);
  }

  void append(const H5Handle& ds, const char* name, hid_t mem_type, const void* data, size_t n) {
    const hsize_t start = count_, k = n, total = count_ + n;
    extend(ds, name, total);
    const H5Handle fspace(H5Dget_space(ds.get()), H5Sclose);
    const H5Handle mspace(H5Screate_simple(1, &k, nullptr), H5Sclose);
    if (!fspace.valid() || !mspace.valid() ||
        H5Sselect_hyperslab(fspace.get(), H5S_SELECT_SET, &start, nullptr, &k, nullptr) < 0 ||
        H5Dwrite(ds.get(), mem_type, mspace.get(), fspace.get(), H5P_DEFAULT, data) < 0)
      fail(std::string("cannot write events/") + name);
  }

  void write_int_attribute(const char* name, int value) {
    const H5Handle space(H5Screate(H5S_SCALAR), H5Sclose);
    const H5Handle a(
        H5Acreate2(file_.get(), name, H5T_STD_I32LE, space.get(), H5P_DEFAULT, H5P_DEFAULT),
        H5Aclose);
    if (!a.valid() || H5Awrite(a.get(), H5T_NATIVE_INT, &value) < 0)
      fail(std::string("cannot write attribute ") + name);
  }

  /// Validates a chunk before any of it is written (so a rejected chunk leaves the file intact).
  void check(const EventBuffer& ev) const {
    const size_t n = ev.size();
    if (ev.x.size() != n || ev.y.size() != n || ev.p.size() != n ||
        (ev.has_labels() && ev.label.size() != n))
      throw std::invalid_argument(path_ + ": event columns of different lengths");
    for (size_t i = 0; i < n; ++i) {
      if (ev.p[i] > 1)
        throw std::invalid_argument(path_ + ": event " + std::to_string(count_ + i) +
                                    ": polarity " + std::to_string(ev.p[i]) + ", expected 0 or 1");
      if (g_.known() && (ev.x[i] >= g_.width || ev.y[i] >= g_.height))
        throw std::invalid_argument(path_ + ": event " + std::to_string(count_ + i) + " at (" +
                                    std::to_string(ev.x[i]) + ", " + std::to_string(ev.y[i]) +
                                    ") outside the " + std::to_string(g_.width) + "x" +
                                    std::to_string(g_.height) + " geometry");
    }
    if (opt_.write_labels)
      for (size_t i = 0; i < ev.label.size(); ++i)
        if (ev.label[i] < -1 || ev.label[i] > 1)
          throw std::invalid_argument(path_ + ": event " + std::to_string(count_ + i) + ": label " +
                                      std::to_string(ev.label[i]) + ", expected -1, 0 or 1");
  }

  std::string path_, temp_;
  Geometry g_;
  WriteOptions opt_;
  H5Handle file_, group_, x_, y_, t_, p_, label_;
  bool created_ = false, committed_ = false, broken_ = false, have_first_ = false;
  int64_t t_offset_ = 0;
  uint64_t count_ = 0, next_ms_ = 0;
  std::vector<uint32_t> trel_;
  std::vector<uint64_t> ms_to_idx_;
};

}  // namespace

std::unique_ptr<EventReader> make_hdf5_reader(const std::string& path, const ReadOptions& o) {
  return std::make_unique<Hdf5Reader>(path, o);
}

std::unique_ptr<EventWriter> make_hdf5_writer(const std::string& path, const Geometry& g,
                                              const WriteOptions& o) {
  return std::make_unique<Hdf5Writer>(path, g, o);
}

}  // namespace premamba::io
