// Output files that appear whole or not at all: written under a temporary name in the target's
// directory (so that the final rename is atomic: same file system) and moved into place when
// complete. Every writer of the library goes through these (events, HDF5, checkpoints, PNG,
// reports), so a failed or interrupted run never leaves a truncated file under the final name.
#pragma once
#include <string>

namespace premamba {

/// A fresh temporary name next to `path`: "<path>.tmp-<pid>-<random>".
std::string temporary_path_for(const std::string& path);

/// Renames the finished `temp` onto `path`. On failure removes `temp` and throws IoError naming
/// `path` and the reason.
void move_into_place(const std::string& temp, const std::string& path);

/// Writes `content` to `path` through a temporary file. Throws IoError (nothing left behind).
void write_file_atomically(const std::string& path, const std::string& content);

}  // namespace premamba
