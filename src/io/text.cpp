// Text events: one event per line, "t x y p [label]", separated by spaces, tabs, commas or
// semicolons. t is seconds (float) or microseconds (integer): detected from the first data line
// (a '.', 'e' or 'E' in t means seconds) unless ReadOptions::text_time_unit says otherwise.
// Lines before the first data line that do not parse are a header: when one names the columns
// (x, y, t / ts / timestamp / time, p / pol / polarity, label; any case; a unit in brackets,
// "t[s]" or "timestamp (us)", sets the time unit), the columns are read in that order (tonic's
// and pandas' "x,y,t,p"), else it is skipped. '#' and '%' lines are comments anywhere (a '#'
// line before the data that names the columns is a header too: our own writer's "# t[us] x y
// p"). A UTF-8 byte-order mark is ignored. Anything else that does not parse is an error
// naming the line. Output: comma-separated with a "t,x,y,p" header for .csv, else spaces.
#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstring>

#include "io_internal.hpp"

namespace premamba::io {
namespace {

bool is_sep(char c) {
  return c == ' ' || c == '\t' || c == ',' || c == ';' || c == '\r';
}

double unit_to_us(TimeUnit u) {
  switch (u) {
    case TimeUnit::Seconds: return 1e6;
    case TimeUnit::Milliseconds: return 1e3;
    case TimeUnit::Nanoseconds: return 1e-3;
    default: return 1.0;
  }
}

class TextReader final : public EventReader {
 public:
  TextReader(std::unique_ptr<ByteSource> src, const ReadOptions& o)
      : src_(std::move(src)), cursor_(*src_, 0, size_t(1) << 20), unit_(o.text_time_unit) {
    info_.path = src_->name();
    info_.format = Format::Text;
    info_.geometry = o.geometry;
  }
  const StreamInfo& info() const override { return info_; }
  double progress() const override { return cursor_.progress(); }

  void decode(EventBuffer& out, size_t max_events) override {
    std::string_view line;
    while (out.size() < max_events && next_line(line)) parse_line(line, out);
    if (!out.empty() && out.has_labels()) info_.has_labels = true;
  }

 private:
  bool next_line(std::string_view& line) {
    for (;;) {
      const uint8_t* d = cursor_.data();
      const size_t a = cursor_.available();
      const void* nl = a ? std::memchr(d, '\n', a) : nullptr;
      if (nl) {
        const size_t len = size_t(static_cast<const uint8_t*>(nl) - d);
        line_buf_.assign(reinterpret_cast<const char*>(d), len);
        cursor_.advance(len + 1);
        ++line_no_;
        line = line_buf_;
        return true;
      }
      if (a > (size_t(1) << 20))
        throw FormatError(src_->name(), at_line(line_no_ + 1), "line longer than 1 MiB");
      if (cursor_.fill(a + 1) > a) continue;  // (a stream: whatever has arrived)
      // End of the input: the last line has no newline.
      if (a == 0) return false;
      line_buf_.assign(reinterpret_cast<const char*>(cursor_.data()), a);  // fill() may move data
      cursor_.advance(a);
      ++line_no_;
      line = line_buf_;
      return true;
    }
  }

  [[noreturn]] void fail(const std::string& msg) const {
    throw FormatError(src_->name(), at_line(line_no_), msg);
  }

  /// Splits s into at most 6 tokens from i on; returns their count (6: more than 5).
  static int tokens(std::string_view s, size_t i, std::string_view (&tok)[6]) {
    int n = 0;
    while (i < s.size() && n < 6) {
      const size_t b = i;
      while (i < s.size() && !is_sep(s[i])) ++i;
      tok[n++] = s.substr(b, i - b);
      while (i < s.size() && is_sep(s[i])) ++i;
    }
    return i < s.size() ? 6 : n;
  }

  /// A header line naming the columns: sets order_ (and the time unit) and returns true. A line
  /// with fewer than 3 column names is a title or a comment, not a header: false (skipped); one
  /// with 3 or more that does not name t, x, y and p once each (and nothing else) is an error.
  bool parse_header(std::string_view s, size_t i) {
    std::string_view tok[6];
    const int n = tokens(s, i, tok);
    int order[5] = {-1, -1, -1, -1, -1};  // column of t, x, y, p, label
    int named = 0;
    bool duplicate = false;
    TimeUnit unit = TimeUnit::Auto;
    for (int c = 0; c < n && c < 5; ++c) {
      std::string name;
      std::string unit_text;
      bool in_unit = false;
      for (char ch : tok[c]) {
        const char lc = char(std::tolower(static_cast<unsigned char>(ch)));
        if (lc == '[' || lc == '(')
          in_unit = true;
        else if (lc == ']' || lc == ')')
          in_unit = false;
        else
          (in_unit ? unit_text : name).push_back(lc);
      }
      int field = -1;
      if (name == "t" || name == "ts" || name == "timestamp" || name == "time") field = 0;
      if (name == "x") field = 1;
      if (name == "y") field = 2;
      if (name == "p" || name == "pol" || name == "polarity") field = 3;
      if (name == "label" || name == "labels") field = 4;
      if (field < 0) continue;
      ++named;
      if (order[field] >= 0) {
        duplicate = true;
        continue;
      }
      order[field] = c;
      if (field == 0 && !unit_text.empty()) {
        if (unit_text == "s")
          unit = TimeUnit::Seconds;
        else if (unit_text == "ms")
          unit = TimeUnit::Milliseconds;
        else if (unit_text == "us")
          unit = TimeUnit::Microseconds;
        else if (unit_text == "ns")
          unit = TimeUnit::Nanoseconds;
      }
    }
    if (named < 3) return false;
    if (duplicate || order[0] < 0 || order[1] < 0 || order[2] < 0 || order[3] < 0 || named != n ||
        n > 5)
      fail("header '" + std::string(s) +
           "' names some columns but not exactly t, x, y, p (and label) once each");
    std::copy(order, order + 5, order_);
    columns_ = n;
    if (unit_ == TimeUnit::Auto) unit_ = unit;
    return true;
  }

  void parse_line(std::string_view s, EventBuffer& out) {
    if (line_no_ == 1 && s.substr(0, 3) == "\xEF\xBB\xBF") s.remove_prefix(3);  // UTF-8 BOM
    size_t i = 0;
    while (i < s.size() && is_sep(s[i])) ++i;
    if (i == s.size()) return;         // blank
    if (s[i] == '#' || s[i] == '%') {  // comment, or a '#' header before the data
      if (!seen_data_ && columns_ == 0 && s[i] == '#') {
        size_t j = i + 1;
        while (j < s.size() && is_sep(s[j])) ++j;
        parse_header(s, j);
      }
      return;
    }
    std::string_view raw[6];
    const int n = tokens(s, i, raw);
    const bool numeric =
        !raw[0].empty() && (std::isdigit(static_cast<unsigned char>(raw[0][0])) ||
                            raw[0][0] == '-' || raw[0][0] == '+' || raw[0][0] == '.');
    if (!seen_data_ && !numeric) {  // header line
      if (columns_ == 0) parse_header(s, i);
      return;
    }
    // Without a label column in the header, a last extra column is a label (v2e-style files
    // label some lines only).
    const bool header_fits = n == columns_ || (order_[4] < 0 && n == columns_ + 1);
    if (columns_ ? !header_fits : (n < 4 || n > 5))
      fail(columns_ ? "expected the header's " + std::to_string(columns_) + " columns, found " +
                          std::to_string(n)
                    : "expected 4 or 5 columns 't x y p [label]', found " + std::to_string(n));
    const int label_col = !columns_        ? (n == 5 ? 4 : -1)
                          : order_[4] >= 0 ? order_[4]
                          : n > columns_   ? columns_
                                           : -1;
    std::string_view tok[5];  // t, x, y, p, label
    for (int f = 0; f < 4; ++f) tok[f] = raw[columns_ ? order_[f] : f];
    if (label_col >= 0) tok[4] = raw[label_col];
    const bool has_label = label_col >= 0;
    if (unit_ == TimeUnit::Auto)
      unit_ = tok[0].find_first_of(".eE") != std::string_view::npos ? TimeUnit::Seconds
                                                                    : TimeUnit::Microseconds;
    seen_data_ = true;
    int64_t t;
    if (unit_ == TimeUnit::Microseconds && parse_int(tok[0], t)) {
    } else {
      double v;
      if (!parse_double(tok[0], v) || !std::isfinite(v))
        fail("timestamp '" + std::string(tok[0]) + "' is not a finite number");
      const double us = v * unit_to_us(unit_);
      if (std::fabs(us) > 9e18) fail("timestamp '" + std::string(tok[0]) + "' out of range");
      t = std::llround(us);
    }
    int64_t x, y, p;
    if (!parse_int(tok[1], x) || x < 0 || x > 65535)
      fail("x '" + std::string(tok[1]) + "' is not an integer in [0, 65535]");
    if (!parse_int(tok[2], y) || y < 0 || y > 65535)
      fail("y '" + std::string(tok[2]) + "' is not an integer in [0, 65535]");
    if (!parse_int(tok[3], p) || (p != 0 && p != 1 && p != -1))
      fail("polarity '" + std::string(tok[3]) + "' is not 0/1 or -1/+1");
    const Geometry& g = info_.geometry;
    if (g.known() && (x >= g.width || y >= g.height))
      fail("(x, y) = (" + std::to_string(x) + ", " + std::to_string(y) + ") outside the " +
           std::to_string(g.width) + "x" + std::to_string(g.height) + " geometry");
    out.push_back(uint16_t(x), uint16_t(y), t, uint8_t(p > 0));
    if (has_label) {
      int64_t l;
      if (!parse_int(tok[4], l) || l < -1 || l > 1)
        fail("label '" + std::string(tok[4]) + "' is not -1, 0 or 1");
      if (out.label.size() + 1 < out.size()) out.label.resize(out.size() - 1, kLabelUnknown);
      out.label.push_back(int8_t(l));
    } else if (out.has_labels()) {
      out.label.push_back(kLabelUnknown);
    }
  }

  static bool parse_int(std::string_view s, int64_t& v) {
    if (!s.empty() && s[0] == '+') s.remove_prefix(1);
    const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
    return r.ec == std::errc() && r.ptr == s.data() + s.size();
  }
  static bool parse_double(std::string_view s, double& v) {
    if (!s.empty() && s[0] == '+') s.remove_prefix(1);
    const auto r = std::from_chars(s.data(), s.data() + s.size(), v);
    return r.ec == std::errc() && r.ptr == s.data() + s.size();
  }

  std::unique_ptr<ByteSource> src_;
  StreamInfo info_;
  Cursor cursor_;
  TimeUnit unit_;
  std::string line_buf_;
  uint64_t line_no_ = 0;
  bool seen_data_ = false;
  int columns_ = 0;                  // columns named by a header (0: none, t x y p [label])
  int order_[5] = {0, 1, 2, 3, -1};  // with a header: the column of t, x, y, p, label
};

class TextWriter final : public EventWriter {
 public:
  TextWriter(const std::string& path, const WriteOptions& o)
      : out_(path), opt_(o), sep_(extension(path) == "csv" ? ',' : ' ') {
    if (o.text_time_unit != TimeUnit::Microseconds && o.text_time_unit != TimeUnit::Seconds)
      throw std::invalid_argument(path + ": text output writes t in us or s");
  }
  void write(const EventBuffer& ev) override {
    const bool labels = opt_.write_labels && ev.has_labels();
    if (!header_done_) {
      // .csv: a plain header row, as pandas and tonic read it; else a '#' comment.
      const std::string t = opt_.text_time_unit == TimeUnit::Seconds ? "t[s]" : "t[us]";
      std::string h = sep_ == ',' ? t + ",x,y,p" : "# " + t + " x y p";
      if (labels) h += sep_ == ',' ? ",label" : " label";
      out_.write(h + "\n");
      header_done_ = true;
    }
    std::string s;
    s.reserve(ev.size() * 24);
    char buf[96];
    for (size_t i = 0; i < ev.size(); ++i) {
      int k;
      if (opt_.text_time_unit == TimeUnit::Seconds) {
        const int64_t t = ev.t[i];
        const int64_t sec = t >= 0 ? t / 1000000 : -((-t + 999999) / 1000000);
        k = std::snprintf(buf, sizeof buf, "%lld.%06lld%c%u%c%u%c%u", (long long)sec,
                          (long long)(t - sec * 1000000), sep_, ev.x[i], sep_, ev.y[i], sep_,
                          ev.p[i]);
      } else {
        k = std::snprintf(buf, sizeof buf, "%lld%c%u%c%u%c%u", (long long)ev.t[i], sep_, ev.x[i],
                          sep_, ev.y[i], sep_, ev.p[i]);
      }
      s.append(buf, size_t(k));
      if (labels) s += sep_ + std::to_string(int(ev.label[i]));
      s.push_back('\n');
    }
    out_.write(s);
  }
  void close() override { out_.commit(); }

 private:
  AtomicFile out_;
  WriteOptions opt_;
  char sep_;
  bool header_done_ = false;
};

}  // namespace

std::unique_ptr<EventReader> make_text_reader(std::unique_ptr<ByteSource> src,
                                              const ReadOptions& o) {
  return std::make_unique<TextReader>(std::move(src), o);
}
std::unique_ptr<EventWriter> make_text_writer(const std::string& path, const Geometry&,
                                              const WriteOptions& o) {
  return std::make_unique<TextWriter>(path, o);
}

}  // namespace premamba::io
