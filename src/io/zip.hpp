// Minimal ZIP container (as numpy's savez / savez_compressed write): stored and deflate members,
// zip64 sizes on reading. Decompression through zlib.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "premamba/io.hpp"

namespace premamba::io {

struct ZipEntry {
  std::string name;
  uint16_t method = 0;  // 0 stored, 8 deflate
  uint32_t crc32 = 0;
  uint64_t compressed_size = 0, size = 0;
  uint64_t local_header_offset = 0;
};

/// Lists the central directory of `src` (throws FormatError naming offsets).
std::vector<ZipEntry> zip_list(const ByteSource& src);
/// Decompresses one member and checks its CRC; errors name "<file>:<member>".
std::vector<uint8_t> zip_read(const ByteSource& src, const ZipEntry& e);

/// Builds a zip image in memory.
class ZipBuilder {
 public:
  /// `align` > 0 (stored members only): pads the local header with an extra field (id "FB", as
  /// torch.save does) so that the member's data starts at a multiple of `align` (e.g. 64).
  void add(const std::string& name, const std::vector<uint8_t>& data, bool compress,
           uint32_t align = 0);
  /// Stored member from a raw buffer (no copy into a vector first).
  void add_stored(const std::string& name, const uint8_t* data, size_t n, uint32_t align = 0);
  std::vector<uint8_t> finish();

 private:
  void local_header(const ZipEntry& z, uint32_t extra_len);
  std::vector<uint8_t> out_;
  std::vector<ZipEntry> entries_;
};

}  // namespace premamba::io
