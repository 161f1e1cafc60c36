#include "io_internal.hpp"
namespace premamba::io {
std::unique_ptr<EventReader> make_hdf5_reader(const std::string& path, const ReadOptions&) {
  throw FormatError(path, "", "HDF5 reading not implemented yet");
}
std::unique_ptr<EventWriter> make_hdf5_writer(const std::string& path, const Geometry&, const WriteOptions&) {
  throw std::invalid_argument(path + ": HDF5 writing not implemented yet");
}
}  // namespace premamba::io
