#include "zip.hpp"

#include <libdeflate.h>
#include <zlib.h>

#include <algorithm>
#include <cstring>

#include "io_internal.hpp"

namespace premamba::io {
namespace {

constexpr uint32_t kLocalSig = 0x04034b50, kCentralSig = 0x02014b50, kEndSig = 0x06054b50,
                   kZip64EndSig = 0x06064b50, kZip64LocatorSig = 0x07064b50;

uint16_t u16(const uint8_t* p) {
  return load_le<uint16_t>(p);
}
uint32_t u32(const uint8_t* p) {
  return load_le<uint32_t>(p);
}
uint64_t u64(const uint8_t* p) {
  return load_le<uint64_t>(p);
}

}  // namespace

std::vector<ZipEntry> zip_list(const ByteSource& src, const std::string& expected) {
  const std::string& file = src.name();
  const uint64_t size = src.size();
  if (size < 22)
    throw FormatError(file, at_byte(0),
                      "not a zip archive (too short for the end record): not " + expected);
  // End of central directory: last 22 bytes unless a comment follows (up to 64 KiB).
  const uint64_t tail_len = std::min<uint64_t>(size, 22 + 65535);
  std::vector<uint8_t> tail(tail_len);
  src.read_exact(size - tail_len, tail.data(), tail_len, "the zip end record");
  int64_t eocd = -1;
  for (int64_t i = int64_t(tail_len) - 22; i >= 0; --i)
    if (u32(&tail[size_t(i)]) == kEndSig) {
      eocd = i;
      break;
    }
  if (eocd < 0)
    throw FormatError(file, at_byte(size),
                      "not a zip archive: end of central directory record missing (truncated, or "
                      "not " +
                          expected + ")");
  const uint8_t* e = &tail[size_t(eocd)];
  uint64_t count = u16(e + 10), cd_size = u32(e + 12), cd_offset = u32(e + 16);
  const uint64_t eocd_abs = size - tail_len + uint64_t(eocd);
  if (cd_offset == 0xFFFFFFFFu || count == 0xFFFF) {
    uint8_t loc[20];
    if (eocd_abs < 20) throw FormatError(file, at_byte(eocd_abs), "zip64 locator missing");
    src.read_exact(eocd_abs - 20, loc, 20, "the zip64 locator");
    if (u32(loc) != kZip64LocatorSig)
      throw FormatError(file, at_byte(eocd_abs - 20), "zip64 locator missing");
    const uint64_t z64 = u64(loc + 8);
    uint8_t rec[56];
    src.read_exact(z64, rec, 56, "the zip64 end record");
    if (u32(rec) != kZip64EndSig)
      throw FormatError(file, at_byte(z64), "bad zip64 end record signature");
    count = u64(rec + 32);
    cd_size = u64(rec + 40);
    cd_offset = u64(rec + 48);
  }
  if (cd_offset > size || cd_size > size - cd_offset)
    throw FormatError(file, at_byte(eocd_abs),
                      "central directory (offset " + std::to_string(cd_offset) + ", " +
                          std::to_string(cd_size) +
                          " bytes) lies outside the file: truncated archive");
  std::vector<uint8_t> cd(cd_size);
  src.read_exact(cd_offset, cd.data(), cd_size, "the zip central directory");
  std::vector<ZipEntry> entries;
  size_t pos = 0;
  for (uint64_t k = 0; k < count; ++k) {
    if (pos + 46 > cd.size() || u32(&cd[pos]) != kCentralSig)
      throw FormatError(file, at_byte(cd_offset + pos),
                        "bad central directory entry " + std::to_string(k));
    const uint8_t* c = &cd[pos];
    ZipEntry z;
    z.method = u16(c + 10);
    z.crc32 = u32(c + 16);
    z.compressed_size = u32(c + 20);
    z.size = u32(c + 24);
    const size_t name_len = u16(c + 28), extra_len = u16(c + 30), comment_len = u16(c + 32);
    z.local_header_offset = u32(c + 42);
    if (pos + 46 + name_len + extra_len + comment_len > cd.size())
      throw FormatError(file, at_byte(cd_offset + pos),
                        "central directory entry runs past its end");
    z.name.assign(reinterpret_cast<const char*>(c + 46), name_len);
    // zip64 extra field (id 1): the 0xFFFFFFFF fields in order size, compressed, offset.
    const uint8_t* x = c + 46 + name_len;
    for (size_t q = 0; q + 4 <= extra_len;) {
      const uint16_t id = u16(x + q), len = u16(x + q + 2);
      if (q + 4 + len > extra_len) break;
      if (id == 1) {
        size_t r = q + 4;
        auto next = [&](uint64_t& field) {
          if (field == 0xFFFFFFFFu && r + 8 <= q + 4 + len) {
            field = u64(x + r);
            r += 8;
          }
        };
        next(z.size);
        next(z.compressed_size);
        next(z.local_header_offset);
      }
      q += 4 + len;
    }
    entries.push_back(z);
    pos += 46 + name_len + extra_len + comment_len;
  }
  return entries;
}

namespace {

/// A deflated member into a buffer of its claimed size by libdeflate (2-3x zlib's speed).
std::vector<uint8_t> inflate_whole(const std::string& where, const std::vector<uint8_t>& comp,
                                   const ZipEntry& z, uint64_t data_off) {
  std::vector<uint8_t> out;
  out.resize(size_t(z.size));
  libdeflate_decompressor* d = libdeflate_alloc_decompressor();
  if (!d) throw FormatError(where, "", "libdeflate: out of memory");
  size_t produced = 0;
  const libdeflate_result r =
      libdeflate_deflate_decompress(d, comp.data(), comp.size(), out.data(), out.size(), &produced);
  libdeflate_free_decompressor(d);
  if (r != LIBDEFLATE_SUCCESS || produced != z.size)
    throw FormatError(
        where, at_byte(data_off),
        "unreadable deflate data (libdeflate: " +
            std::string(r == LIBDEFLATE_BAD_DATA             ? "invalid or truncated data"
                        : r == LIBDEFLATE_INSUFFICIENT_SPACE ? "more data than the header says"
                                                             : "error " + std::to_string(int(r))) +
            "; expected " + std::to_string(z.size) + " bytes" +
            (r == LIBDEFLATE_SUCCESS ? ", got " + std::to_string(produced) : "") + ")");
  return out;
}

/// The same through zlib's streaming inflate: the output grows as it is produced, so a header
/// that claims more than the data gives costs only what the data gives.
std::vector<uint8_t> inflate_streaming(const std::string& where, const std::vector<uint8_t>& comp,
                                       const ZipEntry& z, uint64_t data_off) {
  std::vector<uint8_t> out;
  z_stream s{};
  if (inflateInit2(&s, -MAX_WBITS) != Z_OK) throw FormatError(where, "", "zlib init failed");
  s.next_in = const_cast<uint8_t*>(comp.data());  // zlib reads it only (no ZLIB_CONST)
  s.avail_in = uInt(comp.size());
  int r = Z_OK;
  while (r == Z_OK) {
    const uint64_t have = s.total_out;
    if (have == out.size()) {
      // One byte beyond the claimed size, so that the end of the stream can be seen.
      if (have > z.size) break;  // more data than the header says: reported below
      out.resize(size_t(std::min<uint64_t>(z.size + 1, std::max<uint64_t>(have * 2, 1 << 20))));
    }
    s.next_out = out.data() + have;
    s.avail_out = uInt(std::min<uint64_t>(out.size() - have, 1u << 30));
    r = inflate(&s, Z_NO_FLUSH);
    if (r == Z_BUF_ERROR && s.avail_in == 0) break;  // the input ended inside the stream
    if (r == Z_BUF_ERROR) r = Z_OK;                  // the output was full: grow and go on
  }
  const uint64_t produced = s.total_out;
  inflateEnd(&s);
  if (r != Z_STREAM_END || produced != z.size)
    throw FormatError(where, at_byte(data_off + s.total_in),
                      "unreadable deflate data (zlib: " +
                          std::string(s.msg ? s.msg : std::to_string(r)) + "; expected " +
                          std::to_string(z.size) + " bytes, got " + std::to_string(produced) + ")");
  out.resize(size_t(produced));
  return out;
}

}  // namespace

std::vector<uint8_t> zip_read(const ByteSource& src, const ZipEntry& z) {
  const std::string where = src.name() + ":" + z.name;
  uint8_t lh[30];
  src.read_exact(z.local_header_offset, lh, 30, "a zip local header");
  if (u32(lh) != kLocalSig)
    throw FormatError(where, at_byte(z.local_header_offset), "bad zip local header signature");
  const uint64_t data_off = z.local_header_offset + 30 + u16(lh + 26) + u16(lh + 28);
  if (data_off > src.size() || z.compressed_size > src.size() - data_off)
    throw FormatError(where, at_byte(data_off),
                      "member data (" + std::to_string(z.compressed_size) +
                          " bytes) runs past the end of the file: truncated");
  if (z.size > (uint64_t(1) << 36))
    throw FormatError(where, at_byte(z.local_header_offset),
                      "member too large (" + std::to_string(z.size) + " bytes)");
  std::vector<uint8_t> comp(z.compressed_size);
  src.read_exact(data_off, comp.data(), comp.size(), "zip member data");
  std::vector<uint8_t> out;
  if (z.method == 0) {
    if (z.compressed_size != z.size)
      throw FormatError(where, at_byte(data_off), "stored member with differing sizes");
    out = std::move(comp);
  } else if (z.method == 8) {
    // Deflate expands at most 1032:1 (a 258-byte match per 2 bits, RFC 1951): a header claiming
    // more is refused before any allocation.
    constexpr uint64_t kMaxDeflateRatio = 1032;
    if (z.size > (z.compressed_size + 1) * kMaxDeflateRatio)
      throw FormatError(where, at_byte(z.local_header_offset),
                        "member claims " + std::to_string(z.size) + " bytes from " +
                            std::to_string(z.compressed_size) +
                            " deflated bytes, more than deflate's 1032:1 maximum");
    // Members no more than kWholeBufferRatio times their deflated size (event arrays deflate
    // 1.2-10:1) go into a buffer of the claimed size; a larger claim streams, so that it costs
    // only what the data gives.
    constexpr uint64_t kWholeBufferRatio = 64;
    out = z.size <= (z.compressed_size + 1) * kWholeBufferRatio
              ? inflate_whole(where, comp, z, data_off)
              : inflate_streaming(where, comp, z, data_off);
  } else {
    throw FormatError(
        where, at_byte(z.local_header_offset + 8),
        "compression method " + std::to_string(z.method) + " (expected 0 stored or 8 deflate)");
  }
  const uint32_t crc = uint32_t(libdeflate_crc32(0, out.data(), out.size()));
  if (crc != z.crc32)
    throw FormatError(where, at_byte(data_off), "CRC mismatch: member is corrupt");
  return out;
}

void ZipBuilder::add(const std::string& name, const std::vector<uint8_t>& data, bool compress,
                     uint32_t align) {
  if (!compress) return add_stored(name, data.data(), data.size(), align);
  ZipEntry z;
  z.name = name;
  z.size = data.size();
  z.crc32 = uint32_t(crc32(0L, data.data(), uInt(data.size())));
  z.local_header_offset = out_.size();
  std::vector<uint8_t> comp;
  z_stream s{};
  deflateInit2(&s, Z_DEFAULT_COMPRESSION, Z_DEFLATED, -MAX_WBITS, 8, Z_DEFAULT_STRATEGY);
  comp.resize(deflateBound(&s, uLong(data.size())));
  s.next_in = const_cast<uint8_t*>(data.data());
  s.avail_in = uInt(data.size());
  s.next_out = comp.data();
  s.avail_out = uInt(comp.size());
  deflate(&s, Z_FINISH);
  comp.resize(s.total_out);
  deflateEnd(&s);
  z.method = 8;
  z.compressed_size = comp.size();
  local_header(z, 0);
  out_.insert(out_.end(), comp.begin(), comp.end());
  entries_.push_back(z);
}

void ZipBuilder::add_stored(const std::string& name, const uint8_t* data, size_t n,
                            uint32_t align) {
  ZipEntry z;
  z.name = name;
  z.size = z.compressed_size = n;
  // crc32() takes uInt lengths: feed large members in pieces.
  uLong crc = crc32(0L, Z_NULL, 0);
  for (size_t k = 0; k < n; k += (1u << 30))
    crc = crc32(crc, data + k, uInt(std::min<size_t>(n - k, 1u << 30)));
  z.crc32 = uint32_t(crc);
  z.local_header_offset = out_.size();
  z.method = 0;
  uint32_t pad = 0;
  if (align > 1) {
    const uint64_t bare = out_.size() + 30 + name.size() + 4;  // with the extra field's header
    pad = uint32_t((align - bare % align) % align);
  }
  local_header(z, align > 1 ? 4 + pad : 0);
  if (align > 1) {
    append_le<uint16_t>(out_, 0x4246);  // "FB"
    append_le<uint16_t>(out_, uint16_t(pad));
    out_.insert(out_.end(), pad, uint8_t('Z'));
  }
  out_.insert(out_.end(), data, data + n);
  entries_.push_back(z);
}

namespace {

void check_zip32(const ZipEntry& z) {
  if (z.compressed_size >= 0xFFFFFFFFu || z.size >= 0xFFFFFFFFu ||
      z.local_header_offset >= 0xFFFFFFFFu)
    throw std::length_error(z.name +
                            ": zip members and offsets above 4 GiB are not supported for writing "
                            "(write .npy or .h5 for more)");
}

void append_local_header(std::vector<uint8_t>& out, const ZipEntry& z, uint32_t extra_len) {
  check_zip32(z);
  append_le<uint32_t>(out, kLocalSig);
  append_le<uint16_t>(out, 20);  // version needed
  append_le<uint16_t>(out, 0);   // flags
  append_le<uint16_t>(out, z.method);
  append_le<uint16_t>(out, 0);     // time
  append_le<uint16_t>(out, 0x21);  // date 1980-01-01
  append_le<uint32_t>(out, z.crc32);
  append_le<uint32_t>(out, uint32_t(z.compressed_size));
  append_le<uint32_t>(out, uint32_t(z.size));
  append_le<uint16_t>(out, uint16_t(z.name.size()));
  append_le<uint16_t>(out, uint16_t(extra_len));
  out.insert(out.end(), z.name.begin(), z.name.end());
}

/// The central directory of `entries` starting at `cd_start`, then the end record.
void append_central_directory(std::vector<uint8_t>& out, const std::vector<ZipEntry>& entries,
                              uint64_t cd_start) {
  const size_t begin = out.size();
  for (const auto& z : entries) {
    append_le<uint32_t>(out, kCentralSig);
    append_le<uint16_t>(out, 20);
    append_le<uint16_t>(out, 20);
    append_le<uint16_t>(out, 0);
    append_le<uint16_t>(out, z.method);
    append_le<uint16_t>(out, 0);
    append_le<uint16_t>(out, 0x21);
    append_le<uint32_t>(out, z.crc32);
    append_le<uint32_t>(out, uint32_t(z.compressed_size));
    append_le<uint32_t>(out, uint32_t(z.size));
    append_le<uint16_t>(out, uint16_t(z.name.size()));
    append_le<uint16_t>(out, 0);  // extra
    append_le<uint16_t>(out, 0);  // comment
    append_le<uint16_t>(out, 0);  // disk
    append_le<uint16_t>(out, 0);  // internal attrs
    append_le<uint32_t>(out, 0);  // external attrs
    append_le<uint32_t>(out, uint32_t(z.local_header_offset));
    out.insert(out.end(), z.name.begin(), z.name.end());
  }
  const uint64_t cd_size = out.size() - begin;
  if (cd_start + cd_size >= 0xFFFFFFFFu)
    throw std::length_error("zip archive above 4 GiB is not supported for writing");
  append_le<uint32_t>(out, kEndSig);
  append_le<uint16_t>(out, 0);
  append_le<uint16_t>(out, 0);
  append_le<uint16_t>(out, uint16_t(entries.size()));
  append_le<uint16_t>(out, uint16_t(entries.size()));
  append_le<uint32_t>(out, uint32_t(cd_size));
  append_le<uint32_t>(out, uint32_t(cd_start));
  append_le<uint16_t>(out, 0);
}

}  // namespace

void ZipBuilder::local_header(const ZipEntry& z, uint32_t extra_len) {
  append_local_header(out_, z, extra_len);
}

std::vector<uint8_t> ZipBuilder::finish() {
  append_central_directory(out_, entries_, out_.size());
  return std::move(out_);
}

ZipStreamWriter::~ZipStreamWriter() {
  if (deflating_) deflateEnd(&zs_);
}

void ZipStreamWriter::begin(const std::string& name, bool compress) {
  if (open_) throw std::logic_error("ZipStreamWriter::begin: member " + cur_.name + " still open");
  cur_ = ZipEntry{};
  cur_.name = name;
  cur_.method = compress ? 8 : 0;
  cur_.local_header_offset = out_.tell();
  crc_ = crc32(0L, Z_NULL, 0);
  std::vector<uint8_t> h;
  append_local_header(h, cur_, 0);  // CRC and sizes patched by end()
  out_.write(h.data(), h.size());
  if (compress) {
    zs_ = z_stream{};
    if (deflateInit2(&zs_, Z_DEFAULT_COMPRESSION, Z_DEFLATED, -MAX_WBITS, 8, Z_DEFAULT_STRATEGY) !=
        Z_OK)
      throw std::runtime_error(out_.path() + ": zlib deflateInit2 failed");
    deflating_ = true;
  }
  open_ = true;
}

void ZipStreamWriter::deflate_some(const uint8_t* p, size_t n, int flush) {
  buf_.resize(size_t(1) << 18);
  zs_.next_in = const_cast<uint8_t*>(p);
  zs_.avail_in = uInt(n);
  int r;
  do {
    zs_.next_out = buf_.data();
    zs_.avail_out = uInt(buf_.size());
    r = deflate(&zs_, flush);
    const size_t made = buf_.size() - zs_.avail_out;
    out_.write(buf_.data(), made);
    cur_.compressed_size += made;
  } while (zs_.avail_out == 0 || (flush == Z_FINISH && r != Z_STREAM_END));
}

void ZipStreamWriter::data(const void* data, size_t n) {
  if (!open_) throw std::logic_error("ZipStreamWriter::data: no member open");
  const auto* p = static_cast<const uint8_t*>(data);
  for (size_t k = 0; k < n;) {  // zlib takes uInt lengths
    const size_t m = std::min<size_t>(n - k, size_t(1) << 30);
    crc_ = crc32(crc_, p + k, uInt(m));
    if (deflating_)
      deflate_some(p + k, m, Z_NO_FLUSH);
    else
      out_.write(p + k, m), cur_.compressed_size += m;
    cur_.size += m;
    k += m;
    check_zip32(cur_);
  }
}

void ZipStreamWriter::end() {
  if (!open_) throw std::logic_error("ZipStreamWriter::end: no member open");
  if (deflating_) {
    deflate_some(nullptr, 0, Z_FINISH);
    deflateEnd(&zs_);
    deflating_ = false;
  }
  check_zip32(cur_);
  cur_.crc32 = uint32_t(crc_);
  uint8_t fields[12];
  std::memcpy(fields, &cur_.crc32, 4);  // little-endian, as the loaders assume
  const uint32_t cs = uint32_t(cur_.compressed_size), us = uint32_t(cur_.size);
  std::memcpy(fields + 4, &cs, 4);
  std::memcpy(fields + 8, &us, 4);
  out_.pwrite(cur_.local_header_offset + 14, fields, sizeof fields);
  entries_.push_back(cur_);
  open_ = false;
}

void ZipStreamWriter::finish() {
  if (open_) end();
  std::vector<uint8_t> cd;
  append_central_directory(cd, entries_, out_.tell());
  out_.write(cd.data(), cd.size());
}

}  // namespace premamba::io
