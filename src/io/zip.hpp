// Minimal ZIP container (as numpy's savez / savez_compressed write): stored and deflate members,
// zip64 sizes on reading. Decompression through zlib.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <zlib.h>

#include "io_internal.hpp"
#include "premamba/io.hpp"

namespace premamba::io {

struct ZipEntry {
  std::string name;
  uint16_t method = 0;  // 0 stored, 8 deflate
  uint32_t crc32 = 0;
  uint64_t compressed_size = 0, size = 0;
  uint64_t local_header_offset = 0;
};

/// Lists the central directory of `src` (throws FormatError naming offsets). `expected` names
/// what the file should have been ("an .npz", "a torch.save checkpoint") in the error for a file
/// that is not a zip archive at all.
std::vector<ZipEntry> zip_list(const ByteSource& src, const std::string& expected = "an .npz");
/// Decompresses one member and checks its CRC; errors name "<file>:<member>".
std::vector<uint8_t> zip_read(const ByteSource& src, const ZipEntry& e);

/// Writes a zip into `out` member by member as the data comes, with the memory of one deflate
/// buffer: begin(), data() any number of times, end() (which patches the local header's CRC and
/// sizes); finish() writes the central directory. Members and the archive stay below 4 GiB
/// (no zip64 on writing: std::length_error).
class ZipStreamWriter {
 public:
  explicit ZipStreamWriter(AtomicFile& out) : out_(out) {}
  ~ZipStreamWriter();
  ZipStreamWriter(const ZipStreamWriter&) = delete;
  ZipStreamWriter& operator=(const ZipStreamWriter&) = delete;
  void begin(const std::string& name, bool compress);
  void data(const void* data, size_t n);
  void end();
  void finish();

 private:
  void deflate_some(const uint8_t* p, size_t n, int flush);
  AtomicFile& out_;
  std::vector<ZipEntry> entries_;
  ZipEntry cur_;
  bool open_ = false, deflating_ = false;
  z_stream zs_{};
  unsigned long crc_ = 0;
  std::vector<uint8_t> buf_;
};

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
