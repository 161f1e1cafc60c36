#include "io_internal.hpp"
namespace premamba::io {
std::unique_ptr<EventReader> make_aedat4_reader(std::unique_ptr<ByteSource> src, const ReadOptions&) {
  throw FormatError(src->name(), "", "AEDAT 4 reading not implemented yet");
}
std::unique_ptr<EventWriter> make_aedat4_writer(const std::string& path, const Geometry&, const WriteOptions&) {
  throw std::invalid_argument(path + ": AEDAT 4 writing not implemented yet");
}
}  // namespace premamba::io
