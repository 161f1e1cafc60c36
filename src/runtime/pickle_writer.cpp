// Pickle protocol 2 writer: the opcodes and object layout torch.save (PyTorch 1.13) emits, so
// that both our reader and torch.load / pickle.load read the result.
#include <algorithm>
#include <cstring>
#include <map>
#include <stdexcept>
#include <string>
#include <unordered_set>

#include "runtime/pickle.hpp"

namespace premamba::pickle {
namespace {

// Python decodes BINUNICODE strictly (surrogates aside): reject what it would refuse.
bool valid_utf8(const std::string& s) {
  for (size_t i = 0; i < s.size();) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    size_t n;
    if (c < 0x80)
      n = 0;
    else if (c >= 0xC2 && c <= 0xDF)
      n = 1;
    else if ((c & 0xF0) == 0xE0)
      n = 2;
    else if (c >= 0xF0 && c <= 0xF4)
      n = 3;
    else
      return false;
    if (i + n >= s.size() && n) return false;
    for (size_t k = 1; k <= n; ++k)
      if ((static_cast<unsigned char>(s[i + k]) & 0xC0) != 0x80) return false;
    i += n + 1;
  }
  return true;
}

// Latin-1 bytes as the UTF-8 text Python's _codecs.encode(text, "latin1") turns back into them.
std::string latin1_to_utf8(const std::string& b) {
  std::string out;
  for (unsigned char c : b) {
    if (c < 0x80) {
      out.push_back(char(c));
    } else {
      out.push_back(char(0xC0 | (c >> 6)));
      out.push_back(char(0x80 | (c & 0x3F)));
    }
  }
  return out;
}

class Writer {
 public:
  Pickled run(const Value& root) {
    op(0x80);
    out_.push_back(2);  // PROTO 2
    value(root, "root", 0);
    op(0x2e);  // STOP
    return {std::move(out_), std::move(storages_)};
  }

 private:
  [[noreturn]] static void fail(const std::string& path, const std::string& msg) {
    throw std::invalid_argument("cannot pickle " + path + ": " + msg);
  }
  void op(uint8_t c) { out_.push_back(c); }
  template <typename T>
  void le(T v) {
    uint8_t b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));  // little-endian host (x86-64 / aarch64)
    out_.insert(out_.end(), b, b + sizeof(T));
  }
  void raw(const std::string& s) { out_.insert(out_.end(), s.begin(), s.end()); }

  // Each GLOBAL once, then memo lookups (BINGET), as Python's pickler does.
  void global(const std::string& module, const std::string& name) {
    const std::string key = module + "\n" + name + "\n";
    auto it = memo_.find(key);
    if (it != memo_.end()) {
      if (it->second < 256) {
        op(0x68);  // BINGET
        out_.push_back(uint8_t(it->second));
      } else {
        op(0x6a);  // LONG_BINGET
        le<uint32_t>(it->second);
      }
      return;
    }
    op(0x63);  // GLOBAL
    raw(key);
    const uint32_t idx = uint32_t(memo_.size());
    memo_[key] = idx;
    if (idx < 256) {
      op(0x71);  // BINPUT
      out_.push_back(uint8_t(idx));
    } else {
      op(0x72);  // LONG_BINPUT
      le<uint32_t>(idx);
    }
  }
  void global(const std::string& dotted, const std::string& path, bool) {
    const size_t dot = dotted.rfind('.');
    if (dot == std::string::npos || dot == 0 || dot + 1 == dotted.size())
      fail(path, "global name '" + dotted + "' is not 'module.name'");
    global(dotted.substr(0, dot), dotted.substr(dot + 1));
  }

  void int_op(int64_t v) {
    if (v >= 0 && v <= 0xff) {
      op(0x4b);  // BININT1
      out_.push_back(uint8_t(v));
    } else if (v >= 0 && v <= 0xffff) {
      op(0x4d);  // BININT2
      le<uint16_t>(uint16_t(v));
    } else if (v >= INT32_MIN && v <= INT32_MAX) {
      op(0x4a);  // BININT
      le<int32_t>(int32_t(v));
    } else {
      // LONG1: shortest two's-complement little-endian form.
      uint8_t b[8];
      std::memcpy(b, &v, 8);
      size_t n = 8;
      while (n > 1 &&
             ((b[n - 1] == 0x00 && !(b[n - 2] & 0x80)) || (b[n - 1] == 0xff && (b[n - 2] & 0x80))))
        --n;
      op(0x8a);
      out_.push_back(uint8_t(n));
      out_.insert(out_.end(), b, b + n);
    }
  }
  void float_op(double f) {
    uint64_t u;
    std::memcpy(&u, &f, 8);
    op(0x47);  // BINFLOAT, big-endian
    for (int k = 7; k >= 0; --k) out_.push_back(uint8_t(u >> (8 * k)));
  }
  void str_op(const std::string& s, const std::string& path) {
    if (!valid_utf8(s)) fail(path, "str is not valid UTF-8 (use pickle::bytes for binary data)");
    if (s.size() > 0xffffffffu) fail(path, "str longer than 4 GiB");
    op(0x58);  // BINUNICODE
    le<uint32_t>(uint32_t(s.size()));
    raw(s);
  }
  // Items of a tuple: EMPTY_TUPLE, TUPLE1..3 or MARK ... TUPLE.
  void tuple_of(const std::vector<ValuePtr>& items, const std::string& path, int depth) {
    if (items.empty()) {
      op(0x29);
      return;
    }
    if (items.size() > 3) op(0x28);
    for (size_t k = 0; k < items.size(); ++k)
      value(*check(items[k], path, k), path + "[" + std::to_string(k) + "]", depth + 1);
    op(items.size() > 3 ? 0x74 : uint8_t(0x84 + items.size()));
  }
  static const ValuePtr& check(const ValuePtr& v, const std::string& path, size_t k) {
    if (!v) fail(path + "[" + std::to_string(k) + "]", "null value");
    return v;
  }

  void value(const Value& v, const std::string& path, int depth) {
    // No memo for containers, so a cycle would never end: refuse deep trees instead.
    if (depth > 200) fail(path, "nested deeper than 200 levels (a cycle?)");
    using K = Value::Kind;
    switch (v.kind) {
      case K::None: op(0x4e); break;
      case K::Bool: op(v.i ? 0x88 : 0x89); break;
      case K::Int: int_op(v.i); break;
      case K::Float: float_op(v.f); break;
      case K::String: str_op(v.s, path); break;
      case K::Bytes:  // protocol 2 has no bytes opcode: _codecs.encode(latin-1 text, "latin1")
        global("_codecs", "encode");
        str_op(latin1_to_utf8(v.s), path);
        str_op("latin1", path);
        op(0x86);  // TUPLE2
        op(0x52);  // REDUCE
        break;
      case K::Tuple: tuple_of(v.items, path, depth); break;
      case K::List:
        op(0x5d);                                            // EMPTY_LIST
        for (size_t k = 0; k < v.items.size(); k += 1000) {  // batches of 1000 as Python's
          op(0x28);
          for (size_t j = k; j < std::min(v.items.size(), k + 1000); ++j)
            value(*check(v.items[j], path, j), path + "[" + std::to_string(j) + "]", depth + 1);
          op(0x65);  // APPENDS
        }
        break;
      case K::Dict: dict_op(v, path, depth); break;
      case K::Global: global(v.s, path, true); break;
      case K::Storage: fail(path, "a bare storage (wrap it in a tensor)");
      case K::Tensor: tensor_op(v.array, path); break;
      case K::Object:
        global(v.s, path, true);
        if (v.args && v.args->kind == K::Tuple)
          tuple_of(v.args->items, path + ".args", depth);
        else if (!v.args)
          op(0x29);
        else
          fail(path, "object arguments are a " + v.args->describe() + ", not a tuple");
        op(0x52);  // REDUCE
        if (v.state) {
          value(*v.state, path + ".state", depth + 1);
          op(0x62);  // BUILD
        }
        break;
    }
  }

  void dict_op(const Value& v, const std::string& path, int depth) {
    if (v.items.size() % 2) fail(path, "dict with an odd number of items");
    if (v.ordered) {
      global("collections", "OrderedDict");
      op(0x29);  // EMPTY_TUPLE
      op(0x52);  // REDUCE
    } else {
      op(0x7d);  // EMPTY_DICT
    }
    const size_t n = v.items.size() / 2;
    for (size_t k = 0; k < n; k += 1000) {
      op(0x28);
      for (size_t j = k; j < std::min(n, k + 1000); ++j) {
        const Value& key = *check(v.items[2 * j], path, j);
        const std::string kp = path + "[" + key_text(key) + "]";
        if (!hashable(key)) fail(kp, "a " + key.describe() + " cannot be a dict key");
        value(key, kp, depth + 1);
        value(*check(v.items[2 * j + 1], path, j), kp, depth + 1);
      }
      op(0x75);  // SETITEMS
    }
  }
  static bool hashable(const Value& k) {
    using K = Value::Kind;
    if (k.kind == K::Tuple) {
      for (const auto& x : k.items)
        if (!x || !hashable(*x)) return false;
      return true;
    }
    return k.kind == K::None || k.kind == K::Bool || k.kind == K::Int || k.kind == K::Float ||
           k.kind == K::String || k.kind == K::Bytes;
  }
  static std::string key_text(const Value& k) {
    if (k.kind == Value::Kind::String) return "'" + k.s + "'";
    if (k.kind == Value::Kind::Int) return std::to_string(k.i);
    return k.describe();
  }

  // _rebuild_tensor_v2(storage, offset, size, stride, requires_grad, OrderedDict()) over a
  // contiguous CPU copy; the persistent id is ('storage', torch.<T>Storage, key, 'cpu', numel).
  void tensor_op(const ArrayPtr& t, const std::string& path) {
    if (!t) fail(path, "undefined tensor");
    const char* st = storage_type(t->dtype);
    if (!st) fail(path, "tensor dtype " + t->dtype_name + " has no torch storage type here");
    if (t->bytes.size() != size_t(t->numel()) * element_size(t->dtype))
      fail(path, "tensor of " + std::to_string(t->numel()) + " elements holds " +
                     std::to_string(t->bytes.size()) + " bytes");
    const std::string key = std::to_string(storages_.size());
    storages_.emplace_back(key, t);
    global("torch._utils", "_rebuild_tensor_v2");
    op(0x28);  // MARK (arguments)
    op(0x28);  // MARK (persistent id)
    str_op("storage", path);
    global("torch", st);
    str_op(key, path);
    str_op("cpu", path);
    int_op(t->numel());
    op(0x74);  // TUPLE
    op(0x51);  // BINPERSID
    int_op(0);
    std::vector<ValuePtr> size, stride;
    int64_t s = 1;
    const std::vector<int64_t>& shape = t->shape;
    std::vector<int64_t> strides(shape.size());
    for (size_t d = shape.size(); d-- > 0;) {
      strides[d] = s;
      s *= std::max<int64_t>(shape[d], 1);
    }
    for (size_t d = 0; d < shape.size(); ++d) {
      size.push_back(integer(shape[d]));
      stride.push_back(integer(strides[d]));
    }
    tuple_of(size, path, 0);
    tuple_of(stride, path, 0);
    op(0x89);  // requires_grad False
    global("collections", "OrderedDict");
    op(0x29);
    op(0x52);  // OrderedDict(): backward hooks
    op(0x74);  // TUPLE
    op(0x52);  // REDUCE
  }

  std::vector<uint8_t> out_;
  std::map<std::string, uint32_t> memo_;
  std::vector<std::pair<std::string, ArrayPtr>> storages_;
};

}  // namespace

Pickled dump(const Value& root) {
  return Writer().run(root);
}

}  // namespace premamba::pickle
