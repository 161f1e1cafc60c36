// The HDF5 Blosc filter (registered id 32001), built into premamba so that real DSEC files read
// without an external plugin. Parameters (cd_values) as the reference hdf5-blosc filter defines
// them: [0] filter version, [1] Blosc format version, [2] type size, [3] chunk size in bytes,
// [4] compression level, [5] shuffle (0 none, 1 byte, 2 bit), [6] compressor code (0 blosclz,
// 1 lz4, 2 lz4hc, 3 snappy, 4 zlib, 5 zstd). A Blosc buffer describes itself, so decompression
// needs none of them but checks [3]; compression (tests, and files we may write later) needs
// [2], [4]-[6]. Registered in place of Debian's plugin (io_internal.hpp says why).
#include <blosc.h>
#include <hdf5.h>

#include "io_internal.hpp"

namespace premamba::io {
namespace {

constexpr H5Z_filter_t kBloscFilter = 32001;
// 0: no expectation (then cd_values[3], the writer's chunk size, is checked where present).
thread_local size_t expected_chunk_bytes = 0;

/// The decompressed size a chunk must have, or 0 when nothing says.
size_t required_chunk_bytes(size_t cd_nelmts, const unsigned cd_values[]) {
  if (expected_chunk_bytes) return expected_chunk_bytes;
  return cd_nelmts > 3 ? cd_values[3] : 0;
}

size_t blosc_filter(unsigned flags, size_t cd_nelmts, const unsigned cd_values[], size_t nbytes,
                    size_t* buf_size, void** buf) {
  void* out = nullptr;
  size_t out_size = 0;
  if (flags & H5Z_FLAG_REVERSE) {  // decompress
    // The chunk comes from the file: refuse a header shorter than Blosc's, one that claims more
    // compressed bytes than HDF5 read, and one whose decompressed size is not the chunk's
    // (HDF5 would copy a whole chunk out of a shorter buffer).
    if (nbytes < BLOSC_MIN_HEADER_LENGTH) return 0;
    size_t cbytes = 0, blocksize = 0;
    blosc_cbuffer_sizes(*buf, &out_size, &cbytes, &blocksize);
    if (cbytes < BLOSC_MIN_HEADER_LENGTH || cbytes > nbytes) return 0;
    if (blosc_cbuffer_validate(*buf, cbytes, &out_size) < 0 || out_size == 0) return 0;
    const size_t required = required_chunk_bytes(cd_nelmts, cd_values);
    if (required && out_size != required) return 0;
    out = H5allocate_memory(out_size, false);
    if (!out) return 0;
    const int r = blosc_decompress_ctx(*buf, out, out_size, 1);
    if (r <= 0 || size_t(r) != out_size) {
      H5free_memory(out);
      return 0;  // HDF5 reports the filter failure; the reader turns it into a FormatError
    }
  } else {  // compress
    const size_t typesize = cd_nelmts > 2 && cd_values[2] ? cd_values[2] : 1;
    const int clevel = cd_nelmts > 4 ? int(cd_values[4]) : 5;
    const int shuffle = cd_nelmts > 5 ? int(cd_values[5]) : BLOSC_SHUFFLE;
    const int code = cd_nelmts > 6 ? int(cd_values[6]) : BLOSC_BLOSCLZ;
    const char* compressor = nullptr;
    if (blosc_compcode_to_compname(code, &compressor) < 0) return 0;
    out_size = nbytes + BLOSC_MAX_OVERHEAD;
    out = H5allocate_memory(out_size, false);
    if (!out) return 0;
    const int r = blosc_compress_ctx(clevel, shuffle, typesize, nbytes, *buf, out, out_size,
                                     compressor, 0, 1);
    if (r <= 0) {
      H5free_memory(out);
      return 0;
    }
    out_size = size_t(r);
  }
  H5free_memory(*buf);
  *buf = out;
  *buf_size = out_size;
  return out_size;
}

}  // namespace

bool register_blosc_filter() {
  static const H5Z_class2_t cls = {H5Z_CLASS_T_VERS,   kBloscFilter, 1,       1,
                                   "blosc (premamba)", nullptr,      nullptr, blosc_filter};
  // A registered filter takes precedence over HDF5's plugin path.
  return H5Zregister(&cls) >= 0;
}

ExpectedBloscChunkBytes::ExpectedBloscChunkBytes(size_t bytes) : previous_(expected_chunk_bytes) {
  expected_chunk_bytes = bytes;
}

ExpectedBloscChunkBytes::~ExpectedBloscChunkBytes() {
  expected_chunk_bytes = previous_;
}

}  // namespace premamba::io
