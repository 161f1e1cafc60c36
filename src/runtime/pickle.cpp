#include "runtime/pickle.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <unordered_map>

#include "premamba/error.hpp"

namespace premamba::pickle {

namespace {
struct DTypeInfo {
  DType dtype;
  const char* storage;
  size_t size;
};
constexpr DTypeInfo kDTypes[] = {
    {DType::Float32, "FloatStorage", 4}, {DType::Float64, "DoubleStorage", 8},
    {DType::Float16, "HalfStorage", 2},  {DType::BFloat16, "BFloat16Storage", 2},
    {DType::Int64, "LongStorage", 8},    {DType::Int32, "IntStorage", 4},
    {DType::Int16, "ShortStorage", 2},   {DType::Int8, "CharStorage", 1},
    {DType::UInt8, "ByteStorage", 1},    {DType::Bool, "BoolStorage", 1}};
const DTypeInfo* info(DType d) {
  for (const DTypeInfo& i : kDTypes)
    if (i.dtype == d) return &i;
  return nullptr;
}
/// IEEE half / bfloat16 bits to float.
float half_to_float(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000) << 16, exp = (h >> 10) & 0x1F, man = h & 0x3FF;
  float f;
  if (exp == 0) {
    f = std::ldexp(float(man), -24);
  } else if (exp == 31) {
    f = man ? std::numeric_limits<float>::quiet_NaN() : std::numeric_limits<float>::infinity();
  } else {
    const uint32_t bits = ((exp + 112) << 23) | (man << 13);
    std::memcpy(&f, &bits, 4);
  }
  return sign ? -f : f;
}
}  // namespace

size_t element_size(DType d) {
  const DTypeInfo* i = info(d);
  return i ? i->size : 0;
}
const char* storage_type(DType d) {
  const DTypeInfo* i = info(d);
  return i ? i->storage : nullptr;
}
DType storage_dtype(const std::string& name) {
  for (const DTypeInfo& i : kDTypes)
    if (name == std::string("torch.") + i.storage) return i.dtype;
  return DType::Unsupported;
}

int64_t Array::numel() const {
  int64_t n = 1;
  for (int64_t s : shape) n *= s;
  return n;
}

double Array::element(int64_t i) const {
  const uint8_t* p = bytes.data() + size_t(i) * element_size(dtype);
  const auto get = [p](auto v) {
    std::memcpy(&v, p, sizeof v);
    return double(v);
  };
  switch (dtype) {
    case DType::Float32: return get(float{});
    case DType::Float64: return get(double{});
    case DType::Float16: return half_to_float(uint16_t(get(uint16_t{})));
    case DType::BFloat16: {
      const uint32_t bits = uint32_t(uint16_t(get(uint16_t{}))) << 16;
      float f;
      std::memcpy(&f, &bits, 4);
      return f;
    }
    case DType::Int64: return get(int64_t{});
    case DType::Int32: return get(int32_t{});
    case DType::Int16: return get(int16_t{});
    case DType::Int8: return get(int8_t{});
    case DType::UInt8: return get(uint8_t{});
    case DType::Bool: return get(uint8_t{}) != 0;
    case DType::Unsupported: break;
  }
  throw std::invalid_argument("element of a tensor of unsupported dtype " + dtype_name);
}

std::vector<float> Array::to_float() const {
  const int64_t n = numel();
  std::vector<float> out(static_cast<size_t>(n));
  if (dtype == DType::Float32) {
    if (n) std::memcpy(out.data(), bytes.data(), size_t(n) * 4);
  } else {
    for (int64_t i = 0; i < n; ++i) out[size_t(i)] = float(element(i));
  }
  return out;
}

namespace {

ValuePtr make(Value::Kind k) {
  auto v = std::make_shared<Value>();
  v->kind = k;
  return v;
}

// UTF-8 to Latin-1 bytes (what `_codecs.encode(s, "latin1")` undoes for bytes objects).
std::string utf8_to_latin1(const std::string& s) {
  std::string out;
  for (size_t i = 0; i < s.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    if (c < 0x80) {
      out.push_back(char(c));
    } else if ((c & 0xE0) == 0xC0 && i + 1 < s.size()) {
      out.push_back(char(((c & 0x1F) << 6) | (static_cast<unsigned char>(s[++i]) & 0x3F)));
    } else {
      out.push_back('?');  // not representable in Latin-1: never produced by torch.save
    }
  }
  return out;
}

/// The view (size, stride, offset) of a 1-d storage as a contiguous array.
Array strided_copy(const Array& storage, const std::vector<int64_t>& size,
                   const std::vector<int64_t>& stride, int64_t offset) {
  Array out;
  out.dtype = storage.dtype;
  out.shape = size;
  const size_t es = element_size(storage.dtype);
  const int64_t n = out.numel();
  out.bytes.resize(size_t(n) * es);
  std::vector<int64_t> index(size.size(), 0);
  for (int64_t k = 0; k < n; ++k) {
    int64_t src = offset;
    for (size_t d = 0; d < size.size(); ++d) src += index[d] * stride[d];
    std::memcpy(out.bytes.data() + size_t(k) * es, storage.bytes.data() + size_t(src) * es, es);
    for (size_t d = size.size(); d-- > 0;) {  // next index, last dimension fastest
      if (++index[d] < size[d]) break;
      index[d] = 0;
    }
  }
  return out;
}

class Machine {
 public:
  Machine(const std::vector<uint8_t>& b, const std::string& file, const StorageLoader& load)
      : b_(b), file_(file), load_(load) {}

  ValuePtr run() {
    for (;;) {
      if (pos_ >= b_.size()) fail(pos_, "pickle ends without STOP (truncated data.pkl)");
      const uint64_t at = pos_;
      const uint8_t op = b_[pos_++];
      switch (op) {
        case 0x80: take(1); break;                          // PROTO
        case 0x95: take(8); break;                          // FRAME
        case 0x2e: return pop(at);                          // STOP
        case 0x28: marks_.push_back(stack_.size()); break;  // MARK
        case 0x7d: push(make(Value::Kind::Dict)); break;    // EMPTY_DICT
        case 0x5d: push(make(Value::Kind::List)); break;    // EMPTY_LIST
        case 0x29: push(make(Value::Kind::Tuple)); break;   // EMPTY_TUPLE
        case 0x4e: push(make(Value::Kind::None)); break;    // NONE
        case 0x88:
        case 0x89: {  // NEWTRUE, NEWFALSE
          auto v = make(Value::Kind::Bool);
          v->i = op == 0x88;
          push(v);
          break;
        }
        case 0x4b: push(integer(take(1)[0])); break;  // BININT1
        case 0x4d: {                                  // BININT2
          const uint8_t* p = take(2);
          push(integer(p[0] | (p[1] << 8)));
          break;
        }
        case 0x4a: {  // BININT
          int32_t v;
          std::memcpy(&v, take(4), 4);
          push(integer(v));
          break;
        }
        case 0x8a: {  // LONG1
          const size_t n = take(1)[0];
          if (n > 8) fail(at, "integer wider than 64 bits");
          const uint8_t* p = take(n);
          uint64_t u = 0;
          for (size_t k = 0; k < n; ++k) u |= uint64_t(p[k]) << (8 * k);
          if (n && n < 8 && (p[n - 1] & 0x80)) u |= ~uint64_t(0) << (8 * n);  // sign-extend
          push(integer(int64_t(u)));
          break;
        }
        case 0x47: {  // BINFLOAT: big-endian double
          const uint8_t* p = take(8);
          uint64_t u = 0;
          for (int k = 0; k < 8; ++k) u = (u << 8) | p[k];
          auto v = make(Value::Kind::Float);
          std::memcpy(&v->f, &u, 8);
          push(v);
          break;
        }
        case 0x58:    // BINUNICODE
        case 0x8c:    // SHORT_BINUNICODE
        case 0x8d:    // BINUNICODE8
        case 0x42:    // BINBYTES
        case 0x43: {  // SHORT_BINBYTES
          const size_t width = op == 0x8c || op == 0x43 ? 1 : op == 0x8d ? 8 : 4;
          uint64_t n = 0;
          std::memcpy(&n, take(width), width);
          auto v = make(op == 0x42 || op == 0x43 ? Value::Kind::Bytes : Value::Kind::String);
          v->s.assign(reinterpret_cast<const char*>(take(n)), size_t(n));
          push(v);
          break;
        }
        case 0x63: {  // GLOBAL "module\nname\n"
          auto v = make(Value::Kind::Global);
          const std::string module = line(at);  // two statements: operand order is unspecified
          v->s = module + "." + line(at);
          push(v);
          break;
        }
        case 0x71: memo_[take(1)[0]] = top(at); break;  // BINPUT
        case 0x72: {                                    // LONG_BINPUT
          uint32_t k;
          std::memcpy(&k, take(4), 4);
          memo_[k] = top(at);
          break;
        }
        case 0x94: memo_[uint32_t(memo_.size())] = top(at); break;  // MEMOIZE
        case 0x68: push(memo(at, take(1)[0])); break;               // BINGET
        case 0x6a: {                                                // LONG_BINGET
          uint32_t k;
          std::memcpy(&k, take(4), 4);
          push(memo(at, k));
          break;
        }
        case 0x32: push(top(at)); break;  // DUP
        case 0x30: pop(at); break;        // POP
        case 0x31: pop_mark(at); break;   // POP_MARK
        case 0x74: {                      // TUPLE
          auto v = make(Value::Kind::Tuple);
          v->items = pop_mark(at);
          push(v);
          break;
        }
        case 0x85:
        case 0x86:
        case 0x87: {  // TUPLE1..3
          auto v = make(Value::Kind::Tuple);
          v->items.resize(op - 0x84);
          for (size_t k = v->items.size(); k-- > 0;) v->items[k] = pop(at);
          push(v);
          break;
        }
        case 0x61: {  // APPEND
          auto x = pop(at);
          list(at)->items.push_back(x);
          break;
        }
        case 0x65: {  // APPENDS
          auto xs = pop_mark(at);
          auto l = list(at);
          l->items.insert(l->items.end(), xs.begin(), xs.end());
          break;
        }
        case 0x73: {  // SETITEM
          auto v = pop(at), k = pop(at);
          set_item(at, top(at), k, v);
          break;
        }
        case 0x75: {  // SETITEMS
          auto kv = pop_mark(at);
          if (kv.size() % 2) fail(at, "SETITEMS with an odd number of items");
          auto d = top(at);
          for (size_t k = 0; k < kv.size(); k += 2) set_item(at, d, kv[k], kv[k + 1]);
          break;
        }
        case 0x51: push(persistent(at, pop(at))); break;  // BINPERSID
        case 0x52: {                                      // REDUCE
          auto args = pop(at), fn = pop(at);
          push(reduce(at, fn, args));
          break;
        }
        case 0x81: {  // NEWOBJ
          auto args = pop(at), cls = pop(at);
          auto o = make(Value::Kind::Object);
          o->s = cls->s;
          o->args = args;
          push(o);
          break;
        }
        case 0x62: {  // BUILD
          auto state = pop(at);
          auto obj = top(at);
          if (obj->kind == Value::Kind::Object) obj->state = state;
          break;  // tensors and dicts: their state (hooks, attributes) is not needed
        }
        default: {
          char buf[64];
          std::snprintf(buf, sizeof buf, "unknown pickle opcode 0x%02X", op);
          fail(at, std::string(buf) + " (a torch.save checkpoint uses protocol 2)");
        }
      }
    }
  }

 private:
  [[noreturn]] void fail(uint64_t at, const std::string& msg) const {
    throw FormatError(file_, at_byte(at), msg);
  }
  const uint8_t* take(uint64_t n) {
    if (n > b_.size() - pos_) fail(pos_, "truncated pickle argument");
    const uint8_t* p = b_.data() + pos_;
    pos_ += n;
    return p;
  }
  std::string line(uint64_t at) {
    const size_t start = pos_;
    while (pos_ < b_.size() && b_[pos_] != '\n') ++pos_;
    if (pos_ >= b_.size()) fail(at, "unterminated GLOBAL name");
    return std::string(reinterpret_cast<const char*>(b_.data() + start), pos_++ - start);
  }
  void push(ValuePtr v) { stack_.push_back(std::move(v)); }
  ValuePtr pop(uint64_t at) {
    if (stack_.empty() || (!marks_.empty() && stack_.size() <= marks_.back()))
      fail(at, "pickle stack underflow");
    auto v = std::move(stack_.back());
    stack_.pop_back();
    return v;
  }
  ValuePtr top(uint64_t at) {
    if (stack_.empty()) fail(at, "pickle stack underflow");
    return stack_.back();
  }
  std::vector<ValuePtr> pop_mark(uint64_t at) {
    if (marks_.empty()) fail(at, "no MARK on the pickle stack");
    const size_t m = marks_.back();
    marks_.pop_back();
    std::vector<ValuePtr> items(stack_.begin() + long(m), stack_.end());
    stack_.resize(m);
    return items;
  }
  ValuePtr memo(uint64_t at, uint32_t k) {
    auto it = memo_.find(k);
    if (it == memo_.end()) fail(at, "memo key " + std::to_string(k) + " not defined");
    return it->second;
  }
  ValuePtr list(uint64_t at) {
    auto l = top(at);
    if (l->kind != Value::Kind::List) fail(at, "APPEND to a " + l->describe());
    return l;
  }
  void set_item(uint64_t at, const ValuePtr& d, ValuePtr k, ValuePtr v) {
    if (d->kind == Value::Kind::Object) return;  // e.g. defaultdict contents: not needed
    if (d->kind != Value::Kind::Dict) fail(at, "SETITEM on a " + d->describe());
    d->items.push_back(std::move(k));
    d->items.push_back(std::move(v));
  }
  static int64_t as_int(const ValuePtr& v) { return v->i; }

  ValuePtr persistent(uint64_t at, const ValuePtr& pid) {
    // ('storage', <storage type>, key, location, numel): location (cuda:0) is ignored, every
    // tensor is loaded on the CPU.
    if (pid->kind != Value::Kind::Tuple || pid->items.size() < 5 || pid->items[0]->s != "storage" ||
        pid->items[1]->kind != Value::Kind::Global)
      fail(at, "persistent id is not a torch storage reference");
    const std::string& type = pid->items[1]->s;
    const DType dt = storage_dtype(type);
    if (dt == DType::Unsupported) fail(at, "unsupported storage type " + type);
    const std::string key = pid->items[2]->s;
    auto it = storages_.find(key);
    if (it != storages_.end()) return it->second;
    auto v = make(Value::Kind::Storage);
    v->array = load_(key, dt, pid->items[4]->i);
    storages_[key] = v;
    return v;
  }

  ValuePtr reduce(uint64_t at, const ValuePtr& fn, const ValuePtr& args) {
    if (fn->kind != Value::Kind::Global) fail(at, "REDUCE of a " + fn->describe());
    const std::string& f = fn->s;
    const auto& a = args->items;
    if (f == "collections.OrderedDict" || f == "builtins.dict" || f == "__builtin__.dict") {
      if (!a.empty()) fail(at, f + " with arguments is not supported");
      auto d = make(Value::Kind::Dict);
      d->ordered = f == "collections.OrderedDict";  // written back the same way
      return d;
    }
    if (f == "torch._utils._rebuild_tensor_v2") {
      if (a.size() < 4 || a[0]->kind != Value::Kind::Storage || a[2]->kind != Value::Kind::Tuple ||
          a[3]->kind != Value::Kind::Tuple)
        fail(at, "malformed _rebuild_tensor_v2 arguments");
      std::vector<int64_t> size, stride;
      for (const auto& s : a[2]->items) size.push_back(as_int(s));
      for (const auto& s : a[3]->items) stride.push_back(as_int(s));
      const int64_t offset = as_int(a[1]);
      // Bounds check before as_strided (which would read outside the storage otherwise).
      if (size.size() != stride.size()) fail(at, "tensor size and stride differ in rank");
      if (std::find(size.begin(), size.end(), 0) == size.end()) {
        int64_t last = offset;
        for (size_t k = 0; k < size.size(); ++k) {
          if (size[k] < 0 || stride[k] < 0) fail(at, "negative tensor size or stride");
          last += (size[k] - 1) * stride[k];
        }
        if (offset < 0 || last >= a[0]->array->numel()) fail(at, "tensor view outside its storage");
      }
      auto v = make(Value::Kind::Tensor);
      v->array = std::make_shared<const Array>(strided_copy(*a[0]->array, size, stride, offset));
      return v;
    }
    if (f == "torch._utils._rebuild_parameter") {
      if (a.empty() || a[0]->kind != Value::Kind::Tensor) fail(at, "malformed _rebuild_parameter");
      return a[0];
    }
    if (f == "_codecs.encode") {
      if (a.empty() || a[0]->kind != Value::Kind::String) fail(at, "malformed _codecs.encode");
      auto v = make(Value::Kind::Bytes);
      v->s = utf8_to_latin1(a[0]->s);
      return v;
    }
    if (f == "numpy.core.multiarray.scalar" && a.size() == 2 && a[0]->kind == Value::Kind::Object &&
        a[0]->args && !a[0]->args->items.empty() && a[1]->kind == Value::Kind::Bytes) {
      const std::string code = a[0]->args->items[0]->s;  // numpy.dtype('f8', ...)
      const std::string& raw = a[1]->s;
      if (code == "f8" && raw.size() == 8) {
        auto v = make(Value::Kind::Float);
        std::memcpy(&v->f, raw.data(), 8);
        return v;
      }
      if (code == "f4" && raw.size() == 4) {
        float x;
        std::memcpy(&x, raw.data(), 4);
        auto v = make(Value::Kind::Float);
        v->f = x;
        return v;
      }
      if (code == "i8" && raw.size() == 8) {
        int64_t x;
        std::memcpy(&x, raw.data(), 8);
        return integer(x);
      }
    }
    auto o = make(Value::Kind::Object);  // anything else: kept opaque
    o->s = f;
    o->args = args;
    return o;
  }

  const std::vector<uint8_t>& b_;
  const std::string& file_;
  const StorageLoader& load_;
  uint64_t pos_ = 0;
  std::vector<ValuePtr> stack_;
  std::vector<size_t> marks_;
  std::unordered_map<uint32_t, ValuePtr> memo_;
  std::unordered_map<std::string, ValuePtr> storages_;
};

}  // namespace

ValuePtr Value::get(const std::string& key) const {
  if (kind != Kind::Dict) return nullptr;
  for (size_t k = 0; k + 1 < items.size(); k += 2)
    if (items[k]->kind == Kind::String && items[k]->s == key) return items[k + 1];
  return nullptr;
}

ValuePtr Value::get(int64_t key) const {
  if (kind != Kind::Dict) return nullptr;
  for (size_t k = 0; k + 1 < items.size(); k += 2)
    if (items[k]->kind == Kind::Int && items[k]->i == key) return items[k + 1];
  return nullptr;
}

ValuePtr Value::at(const std::string& key) const {
  if (auto v = get(key)) return v;
  throw std::out_of_range("no key '" + key + "' in a " + describe());
}

Value& Value::set(ValuePtr key, ValuePtr value) {
  if (kind != Kind::Dict) throw std::invalid_argument("set() on a " + describe());
  if (!key || !value) throw std::invalid_argument("set() with a null key or value");
  for (size_t k = 0; k + 1 < items.size(); k += 2) {
    const Value& o = *items[k];
    if (o.kind == key->kind && ((o.kind == Kind::String && o.s == key->s) ||
                                ((o.kind == Kind::Int || o.kind == Kind::Bool) && o.i == key->i))) {
      items[k + 1] = std::move(value);
      return *this;
    }
  }
  items.push_back(std::move(key));
  items.push_back(std::move(value));
  return *this;
}

Value& Value::set(const std::string& key, ValuePtr value) {
  return set(str(key), std::move(value));
}

Value& Value::push_back(ValuePtr value) {
  if (kind != Kind::List) throw std::invalid_argument("push_back() on a " + describe());
  if (!value) throw std::invalid_argument("push_back() of a null value");
  items.push_back(std::move(value));
  return *this;
}

namespace {
[[noreturn]] void wrong_kind(const Value& v, const char* want) {
  throw std::invalid_argument(std::string("expected ") + want + ", found a " + v.describe());
}
}  // namespace

int64_t Value::as_int() const {
  if (kind != Kind::Int && kind != Kind::Bool) wrong_kind(*this, "an int");
  return i;
}
double Value::as_float() const {
  if (kind == Kind::Float) return f;
  if (kind == Kind::Int || kind == Kind::Bool) return double(i);
  if (kind == Kind::Tensor && array && array->numel() == 1) return array->element(0);
  wrong_kind(*this, "a float");
}
bool Value::as_bool() const {
  if (kind != Kind::Int && kind != Kind::Bool) wrong_kind(*this, "a bool");
  return i != 0;
}
const std::string& Value::as_str() const {
  if (kind != Kind::String && kind != Kind::Bytes) wrong_kind(*this, "a str");
  return s;
}
const Array& Value::as_array() const {
  if (kind != Kind::Tensor || !array) wrong_kind(*this, "a tensor");
  return *array;
}

ValuePtr none() {
  return make(Value::Kind::None);
}
ValuePtr boolean(bool b) {
  auto v = make(Value::Kind::Bool);
  v->i = b;
  return v;
}
ValuePtr integer(int64_t i) {
  auto v = make(Value::Kind::Int);
  v->i = i;
  return v;
}
ValuePtr real(double f) {
  auto v = make(Value::Kind::Float);
  v->f = f;
  return v;
}
ValuePtr str(std::string s) {
  auto v = make(Value::Kind::String);
  v->s = std::move(s);
  return v;
}
ValuePtr bytes(std::string b) {
  auto v = make(Value::Kind::Bytes);
  v->s = std::move(b);
  return v;
}
ValuePtr tensor(Array a) {
  auto v = make(Value::Kind::Tensor);
  v->array = std::make_shared<const Array>(std::move(a));
  return v;
}
ValuePtr tuple(std::vector<ValuePtr> items) {
  auto v = make(Value::Kind::Tuple);
  v->items = std::move(items);
  return v;
}
ValuePtr list(std::vector<ValuePtr> items) {
  auto v = make(Value::Kind::List);
  v->items = std::move(items);
  return v;
}
ValuePtr dict() {
  return make(Value::Kind::Dict);
}
ValuePtr ordered_dict() {
  auto v = make(Value::Kind::Dict);
  v->ordered = true;
  return v;
}

std::string Value::describe() const {
  switch (kind) {
    case Kind::None: return "None";
    case Kind::Bool: return "bool";
    case Kind::Int: return "int";
    case Kind::Float: return "float";
    case Kind::String: return "str";
    case Kind::Bytes: return "bytes";
    case Kind::Tuple: return "tuple";
    case Kind::List: return "list";
    case Kind::Dict: return "dict";
    case Kind::Global: return "global " + s;
    case Kind::Storage: return "storage";
    case Kind::Tensor: {
      std::string d = "tensor [";
      for (size_t k = 0; array && k < array->shape.size(); ++k)
        d += (k ? ", " : "") + std::to_string(array->shape[k]);
      return d + "]";
    }
    case Kind::Object: return "object " + s;
  }
  return "?";
}

ValuePtr unpickle(const std::vector<uint8_t>& bytes, const std::string& file,
                  const StorageLoader& load_storage) {
  return Machine(bytes, file, load_storage).run();
}

}  // namespace premamba::pickle
