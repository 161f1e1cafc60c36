#include "npy.hpp"

#include <cmath>
#include <cstring>
#include <limits>
#include <set>
#include <string>
#include <type_traits>

#include "premamba/error.hpp"

namespace premamba::io {
namespace {

// A tiny parser for the Python literal in the .npy header:
// {'descr': <str | list of tuples>, 'fortran_order': bool, 'shape': (ints,)}.
class Literal {
 public:
  Literal(const std::string& s, const std::string& file, uint64_t header_offset)
      : s_(s), file_(file), base_(header_offset) {}

  [[noreturn]] void fail(const std::string& expected) const {
    throw FormatError(file_, at_byte(base_ + i_), "malformed .npy header: expected " + expected);
  }
  void ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\n' || s_[i_] == '\t')) ++i_;
  }
  bool peek(char c) {
    ws();
    return i_ < s_.size() && s_[i_] == c;
  }
  void expect(char c) {
    if (!peek(c)) fail(std::string("'") + c + "'");
    ++i_;
  }
  bool accept(char c) {
    if (!peek(c)) return false;
    ++i_;
    return true;
  }
  std::string str() {
    ws();
    if (i_ >= s_.size() || (s_[i_] != '\'' && s_[i_] != '"')) fail("a quoted string");
    const char q = s_[i_++];
    const size_t start = i_;
    while (i_ < s_.size() && s_[i_] != q) ++i_;
    if (i_ >= s_.size()) fail("closing quote");
    return s_.substr(start, i_++ - start);
  }
  uint64_t integer() {
    ws();
    const size_t start = i_;
    while (i_ < s_.size() && s_[i_] >= '0' && s_[i_] <= '9') ++i_;
    if (start == i_) fail("an integer");
    if (i_ - start > 18) fail("an integer below 10^18");
    uint64_t v = std::stoull(s_.substr(start, i_ - start));
    if (i_ < s_.size() && s_[i_] == 'L') ++i_;  // Python 2 long literal
    return v;
  }
  std::string word() {
    ws();
    const size_t start = i_;
    while (i_ < s_.size() && std::isalpha(static_cast<unsigned char>(s_[i_]))) ++i_;
    return s_.substr(start, i_ - start);
  }
  std::vector<uint64_t> tuple_of_ints() {
    std::vector<uint64_t> v;
    expect('(');
    while (!accept(')')) {
      v.push_back(integer());
      if (!accept(',')) {
        expect(')');
        break;
      }
    }
    return v;
  }
  size_t pos() const { return i_; }

 private:
  const std::string& s_;
  const std::string& file_;
  uint64_t base_;
  size_t i_ = 0;
};

NpyScalar parse_scalar(const std::string& d, Literal& lit) {
  // "<i8", "|u1", ">f4" (big-endian rejected), "|b1", "|V3", "<f8", "u1" (no order char)
  std::string s = d;
  char order = '|';
  if (!s.empty() && (s[0] == '<' || s[0] == '>' || s[0] == '|' || s[0] == '=')) {
    order = s[0];
    s = s.substr(1);
  }
  if (s.size() < 2) lit.fail("a dtype like '<i8', got '" + d + "'");
  NpyScalar t;
  t.kind = s[0];
  try {
    t.size = std::stoi(s.substr(1));
  } catch (...) {
    lit.fail("a dtype like '<i8', got '" + d + "'");
  }
  const bool ok_kind =
      t.kind == 'i' || t.kind == 'u' || t.kind == 'f' || t.kind == 'b' || t.kind == 'V';
  const bool ok_size = t.kind == 'V'   ? t.size > 0
                       : t.kind == 'f' ? (t.size == 4 || t.size == 8)
                       : t.kind == 'b' ? t.size == 1
                                       : (t.size == 1 || t.size == 2 || t.size == 4 || t.size == 8);
  if (!ok_kind || !ok_size)
    lit.fail("an integer, float or bool dtype (i1-i8, u1-u8, f4, f8, b1), got '" + d + "'");
  if (order == '>' && t.size > 1) lit.fail("a little-endian dtype, got big-endian '" + d + "'");
  return t;
}

template <typename T>
bool convert_element(const uint8_t* p, const NpyScalar& s, T& out) {
  auto fit = [&](auto v) -> bool {
    using V = decltype(v);
    if constexpr (std::is_floating_point_v<T>) {
      out = static_cast<T>(v);
      return true;
    } else if constexpr (std::is_floating_point_v<V>) {
      if (!std::isfinite(v) || v != std::floor(v)) return false;
      if (v < double(std::numeric_limits<T>::min()) || v > double(std::numeric_limits<T>::max()))
        return false;
      out = static_cast<T>(v);
      return true;
    } else if constexpr (std::is_signed_v<V>) {
      if (v < 0 && !std::is_signed_v<T>) return false;
      if constexpr (std::is_signed_v<T>) {
        if (v < int64_t(std::numeric_limits<T>::min())) return false;
      }
      if (v > 0 && uint64_t(v) > uint64_t(std::numeric_limits<T>::max())) return false;
      out = static_cast<T>(v);
      return true;
    } else {
      if (uint64_t(v) > uint64_t(std::numeric_limits<T>::max())) return false;
      out = static_cast<T>(v);
      return true;
    }
  };
  auto ld = [&](auto tag) {
    decltype(tag) v;
    std::memcpy(&v, p, sizeof v);
    return fit(v);
  };
  switch (s.kind) {
    case 'b': return ld(uint8_t{});
    case 'i':
      switch (s.size) {
        case 1: return ld(int8_t{});
        case 2: return ld(int16_t{});
        case 4: return ld(int32_t{});
        default: return ld(int64_t{});
      }
    case 'u':
      switch (s.size) {
        case 1: return ld(uint8_t{});
        case 2: return ld(uint16_t{});
        case 4: return ld(uint32_t{});
        default: return ld(uint64_t{});
      }
    case 'f': return s.size == 4 ? ld(float{}) : ld(double{});
    default: return false;
  }
}

}  // namespace

uint64_t NpyArray::count() const {
  uint64_t n = 1;
  for (uint64_t d : shape) n *= d;
  return n;
}

const NpyField* NpyArray::field(const std::string& name) const {
  for (const auto& f : fields)
    if (f.name == name) return &f;
  return nullptr;
}

template <typename T>
std::vector<T> NpyArray::column(const std::string& name, const std::string& file,
                                const std::string& what) const {
  const NpyField* f = field(name);
  if (!f) throw FormatError(file, "field '" + name + "'", "missing (needed for " + what + ")");
  if (f->type.kind == 'V')
    throw FormatError(file, "field '" + name + "'", "is padding, not a number");
  const uint64_t n = count();
  std::vector<T> out(n);
  const uint8_t* base = data.data() + f->offset;
  for (uint64_t i = 0; i < n; ++i) {
    if (!convert_element(base + i * record_size, f->type, out[i])) {
      // Report the offending value.
      double v = 0;
      convert_element(base + i * record_size, f->type, v);
      throw FormatError(file,
                        "element " + std::to_string(i) + " of " +
                            (name.empty() ? "the array" : "field '" + name + "'"),
                        "value " + std::to_string(v) + " does not fit " + what);
    }
  }
  return out;
}

template std::vector<uint16_t> NpyArray::column(const std::string&, const std::string&,
                                                const std::string&) const;
template std::vector<int64_t> NpyArray::column(const std::string&, const std::string&,
                                               const std::string&) const;
template std::vector<uint8_t> NpyArray::column(const std::string&, const std::string&,
                                               const std::string&) const;
template std::vector<int8_t> NpyArray::column(const std::string&, const std::string&,
                                              const std::string&) const;
template std::vector<int32_t> NpyArray::column(const std::string&, const std::string&,
                                               const std::string&) const;
template std::vector<float> NpyArray::column(const std::string&, const std::string&,
                                             const std::string&) const;
template std::vector<double> NpyArray::column(const std::string&, const std::string&,
                                              const std::string&) const;

NpyArray parse_npy(const uint8_t* b, size_t n, const std::string& file) {
  NpyArray a = parse_npy_header(b, n, n, file);
  a.data.assign(b + a.data_offset, b + a.data_offset + a.count() * a.record_size);
  return a;
}

NpyArray parse_npy_header(const uint8_t* b, size_t n, uint64_t total, const std::string& file) {
  static const uint8_t kMagic[6] = {0x93, 'N', 'U', 'M', 'P', 'Y'};
  if (n < 10 || std::memcmp(b, kMagic, 6) != 0)
    throw FormatError(file, at_byte(0), "not a .npy array (expected the magic \\x93NUMPY)");
  const int major = b[6];
  size_t header_len, header_start;
  if (major == 1) {
    header_len = uint16_t(b[8] | (b[9] << 8));
    header_start = 10;
  } else if (major == 2 || major == 3) {
    if (n < 12) throw FormatError(file, at_byte(8), "truncated .npy header length");
    uint32_t l;
    std::memcpy(&l, b + 8, 4);
    header_len = l;
    header_start = 12;
  } else {
    throw FormatError(
        file, at_byte(6),
        "unsupported .npy version " + std::to_string(major) + " (expected 1, 2 or 3)");
  }
  if (header_start + header_len > n)
    throw FormatError(file, at_byte(header_start),
                      "truncated .npy header: " + std::to_string(header_len) + " bytes announced");
  const std::string h(reinterpret_cast<const char*>(b + header_start), header_len);
  Literal lit(h, file, header_start);
  NpyArray a;
  bool have_descr = false, have_shape = false, fortran = false;
  lit.expect('{');
  std::set<std::string> seen;
  while (!lit.accept('}')) {
    const std::string key = lit.str();
    // A second 'descr' would add fields to the first one's with offsets past its records.
    if (!seen.insert(key).second) lit.fail("each key once, got a second '" + key + "'");
    lit.expect(':');
    if (key == "descr") {
      have_descr = true;
      if (lit.peek('[')) {
        a.structured = true;
        lit.expect('[');
        size_t off = 0;
        while (!lit.accept(']')) {
          lit.expect('(');
          NpyField f;
          f.name = lit.str();
          lit.expect(',');
          f.type = parse_scalar(lit.str(), lit);
          if (lit.accept(',')) {
            const auto sub = lit.tuple_of_ints();
            if (!sub.empty()) lit.fail("scalar fields (no sub-array shape)");
          }
          lit.expect(')');
          f.offset = off;
          off += size_t(f.type.size);
          a.fields.push_back(f);
          if (!lit.accept(',')) {
            lit.expect(']');
            break;
          }
        }
        a.record_size = off;
      } else {
        NpyField f;
        f.type = parse_scalar(lit.str(), lit);
        a.fields.push_back(f);
        a.record_size = size_t(f.type.size);
      }
    } else if (key == "fortran_order") {
      const std::string w = lit.word();
      if (w != "True" && w != "False") lit.fail("True or False");
      fortran = w == "True";
    } else if (key == "shape") {
      have_shape = true;
      a.shape = lit.tuple_of_ints();
    } else {
      lit.fail("one of the keys descr, fortran_order, shape");
    }
    if (!lit.accept(',')) {
      lit.expect('}');
      break;
    }
  }
  if (!have_descr || !have_shape) lit.fail("both 'descr' and 'shape'");
  if (fortran && a.shape.size() > 1) lit.fail("C order (fortran_order False)");
  if (a.record_size == 0) lit.fail("a non-empty dtype");
  const size_t data_start = header_start + header_len;
  const uint64_t cnt = a.count();
  if (cnt > (uint64_t(1) << 40) / a.record_size)
    throw FormatError(file, at_byte(header_start),
                      "array too large: " + std::to_string(cnt) + " elements");
  const uint64_t need = cnt * a.record_size;
  if (total - data_start < need)
    throw FormatError(file, at_byte(data_start),
                      "truncated .npy data: expected " + std::to_string(need) + " bytes, found " +
                          std::to_string(total - data_start));
  a.data_offset = data_start;
  return a;
}

std::vector<uint8_t> make_npy(const std::string& descr, const std::vector<uint64_t>& shape,
                              const void* data, size_t data_bytes) {
  std::string dict = "{'descr': " + descr + ", 'fortran_order': False, 'shape': (";
  for (size_t i = 0; i < shape.size(); ++i)
    dict += std::to_string(shape[i]) + (shape.size() == 1 ? "," : i + 1 < shape.size() ? ", " : "");
  dict += "), }";
  // Pad with spaces so that the data starts on a 64-byte boundary (numpy >= 1.x convention),
  // newline-terminated.
  const bool v2 = dict.size() + 11 > 65535;
  const size_t prefix = v2 ? 12 : 10;
  size_t total = prefix + dict.size() + 1;
  const size_t pad = (64 - total % 64) % 64;
  dict.append(pad, ' ');
  dict.push_back('\n');
  std::vector<uint8_t> out = {0x93, 'N', 'U', 'M', 'P', 'Y', uint8_t(v2 ? 2 : 1), 0};
  const uint32_t hl = uint32_t(dict.size());
  out.push_back(uint8_t(hl & 0xff));
  out.push_back(uint8_t((hl >> 8) & 0xff));
  if (v2) {
    out.push_back(uint8_t((hl >> 16) & 0xff));
    out.push_back(uint8_t(hl >> 24));
  }
  out.insert(out.end(), dict.begin(), dict.end());
  const auto* d = static_cast<const uint8_t*>(data);
  out.insert(out.end(), d, d + data_bytes);
  return out;
}

template <>
std::string npy_descr<int8_t>() {
  return "|i1";
}
template <>
std::string npy_descr<uint8_t>() {
  return "|u1";
}
template <>
std::string npy_descr<int16_t>() {
  return "<i2";
}
template <>
std::string npy_descr<uint16_t>() {
  return "<u2";
}
template <>
std::string npy_descr<int32_t>() {
  return "<i4";
}
template <>
std::string npy_descr<uint32_t>() {
  return "<u4";
}
template <>
std::string npy_descr<int64_t>() {
  return "<i8";
}
template <>
std::string npy_descr<uint64_t>() {
  return "<u8";
}
template <>
std::string npy_descr<float>() {
  return "<f4";
}
template <>
std::string npy_descr<double>() {
  return "<f8";
}

}  // namespace premamba::io
