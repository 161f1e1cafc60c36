// NumPy .npy arrays (format versions 1-3): parsing of the header and typed column access.
// Used by the .npy event format, by the members of .npz windows and by label files.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace premamba::io {

/// One scalar dtype: kind 'i' (signed), 'u' (unsigned), 'f' (float), 'b' (bool), 'V' (padding).
struct NpyScalar {
  char kind = 'V';
  int size = 0;  // bytes
};

struct NpyField {
  std::string name;  // "" for a plain (non-structured) array
  NpyScalar type;
  size_t offset = 0;  // byte offset inside one record
};

struct NpyArray {
  std::vector<NpyField> fields;  // one unnamed field for plain arrays
  size_t record_size = 0;        // bytes per element (itemsize)
  std::vector<uint64_t> shape;
  bool structured = false;
  std::vector<uint8_t> data;  // count() * record_size bytes, little-endian
  uint64_t data_offset = 0;   // where the data starts in the .npy image

  uint64_t count() const;  // product of shape (1 for a 0-d array)
  const NpyField* field(const std::string& name) const;
  /// Converts one field (name "" = the plain array) to T. Integer targets reject non-integral or
  /// out-of-range values (floats must be whole numbers) naming `what` and the element index.
  template <typename T>
  std::vector<T> column(const std::string& name, const std::string& file,
                        const std::string& what) const;
};

/// Parses a complete .npy image. `file` names the input in errors (e.g. "a.npz:x.npy").
NpyArray parse_npy(const uint8_t* bytes, size_t n, const std::string& file);
/// Parses only the header: `bytes` holds the first `n` bytes (at least the whole header) of an
/// image of `total_size` bytes, which must hold all the data the header announces. No data.
NpyArray parse_npy_header(const uint8_t* bytes, size_t n, uint64_t total_size,
                          const std::string& file);

/// Serializes a .npy (version 1.0, or 2.0 when the header needs it). descr is the numpy dtype
/// literal ("'<i8'" or "[('t', '<i8'), ...]"); data holds count * itemsize bytes.
std::vector<uint8_t> make_npy(const std::string& descr, const std::vector<uint64_t>& shape,
                              const void* data, size_t data_bytes);

/// numpy descr of a native type: "<i8", "<u2", "|u1", "<f4", ...
template <typename T>
std::string npy_descr();

template <typename T>
std::vector<uint8_t> make_npy_column(const std::vector<T>& v) {
  return make_npy("'" + npy_descr<T>() + "'", {v.size()}, v.data(), v.size() * sizeof(T));
}

}  // namespace premamba::io
