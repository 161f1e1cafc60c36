// Error types carried across the API boundary. Messages are one line and name the input.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>

namespace premamba {

/// Malformed input: names the file, where (byte offset, line or field) and what was expected.
/// what() is "<file>: <where>: <message>".
class FormatError : public std::runtime_error {
 public:
  FormatError(std::string file, std::string where, std::string message);
  const std::string& file() const { return file_; }
  const std::string& where() const { return where_; }
  const std::string& message() const { return message_; }

 private:
  std::string file_, where_, message_;
};

/// Helpers for the common "where" forms.
std::string at_byte(uint64_t offset);  // "byte 1234"
std::string at_line(uint64_t line);    // "line 12"

/// An I/O failure of the operating system (cannot open, read or write): names the file and errno.
class IoError : public std::runtime_error {
 public:
  explicit IoError(const std::string& what) : std::runtime_error(what) {}
};

/// The reader of standard output went away (a pipe closed downstream: `| head`). Not a
/// failure of the run: the CLI ends it quietly with status 0, as the data asked for was taken.
class BrokenPipe : public IoError {
 public:
  explicit BrokenPipe(const std::string& what) : IoError(what) {}
};

/// A bad option value, thrown by the library's validators (DerainerOptions, SimulateOptions,
/// EvalOptions). `option()` is the option's user-facing name in snake_case (`drop_size`,
/// `stride`, `threshold`): the Python keyword, and the CLI flag with '-' for '_' (the CLI
/// reports `--drop-size 3,1 mm: ...`). what() is "<option> <message>": the message goes on
/// from the option's name and gives the value.
class OptionError : public std::invalid_argument {
 public:
  OptionError(std::string option, const std::string& message);
  const std::string& option() const { return option_; }
  const std::string& message() const { return message_; }

 private:
  std::string option_, message_;
};

}  // namespace premamba
