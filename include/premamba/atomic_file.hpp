// Output files that appear whole or not at all: written under a temporary name in the target's
// directory (so that the final rename is atomic: same file system) and moved into place when
// complete. Every writer of the library goes through these (events, HDF5, checkpoints, PNG,
// reports), so a failed or interrupted run never leaves a truncated file under the final name.
#pragma once
#include <string>

namespace premamba {

/// A fresh temporary name next to `path`: "<path>.tmp-<pid>-<random>". The name is registered
/// as an output in progress until move_into_place or discard_temporary.
std::string temporary_path_for(const std::string& path);

/// Renames the finished `temp` onto `path`. On failure removes `temp` and throws IoError naming
/// `path` and the reason.
void move_into_place(const std::string& temp, const std::string& path);

/// Removes an unfinished `temp` (no error if it is not there).
void discard_temporary(const std::string& temp);
/// Unregisters a `temp` that was never created, without touching the file system (a file of
/// that name, if any, is not ours to remove).
void forget_temporary(const std::string& temp);

/// Makes SIGINT, SIGTERM, SIGHUP and SIGPIPE remove every registered temporary before the
/// process dies of the signal (the handler then restores the default action and re-raises
/// it, so the exit status says which signal). Idempotent. The CLI installs it; a program with
/// its own handlers (Python turns SIGINT into KeyboardInterrupt, whose unwinding removes the
/// temporaries) need not. At most 256 temporaries at once are covered.
void install_signal_cleanup();

/// Writes `content` to `path` through a temporary file. Throws IoError (nothing left behind).
void write_file_atomically(const std::string& path, const std::string& content);

}  // namespace premamba
