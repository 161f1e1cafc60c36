#include "premamba/error.hpp"

namespace premamba {

FormatError::FormatError(std::string file, std::string where, std::string message)
    : std::runtime_error(file + ": " + (where.empty() ? "" : where + ": ") + message),
      file_(std::move(file)),
      where_(std::move(where)),
      message_(std::move(message)) {}

std::string at_byte(uint64_t offset) {
  return "byte " + std::to_string(offset);
}
std::string at_line(uint64_t line) {
  return "line " + std::to_string(line);
}

OptionError::OptionError(std::string option, const std::string& message)
    : std::invalid_argument(option + " " + message),
      option_(std::move(option)),
      message_(message) {}

}  // namespace premamba
