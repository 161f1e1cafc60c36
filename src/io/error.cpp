#include "premamba/error.hpp"

namespace premamba {

namespace {
// Messages often quote bytes of the input (a header value, a text line). what() is a C string,
// so a NUL byte would cut the message there, and other control bytes garble a terminal: write
// them as \xNN (issue 14, item 21).
std::string printable(std::string s) {
  static const char* kHex = "0123456789abcdef";
  std::string out;
  out.reserve(s.size());
  for (const char ch : s) {
    const auto c = static_cast<unsigned char>(ch);
    if (c < 0x20 || c == 0x7F) {
      out += "\\x";
      out += kHex[c >> 4];
      out += kHex[c & 15];
    } else {
      out += ch;
    }
  }
  return out;
}
}  // namespace

FormatError::FormatError(std::string file, std::string where, std::string message)
    : std::runtime_error(printable(file + ": " + (where.empty() ? "" : where + ": ") + message)),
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
    : std::invalid_argument(printable(option + " " + message)),
      option_(std::move(option)),
      message_(message) {}

}  // namespace premamba
