#include <algorithm>
#include <numeric>
#include <stdexcept>
#include <string>

#include "premamba/events.hpp"

namespace premamba {

void EventBuffer::clear() {
  x.clear();
  y.clear();
  t.clear();
  p.clear();
  label.clear();
  prob.clear();
}

void EventBuffer::reserve(size_t n) {
  x.reserve(n);
  y.reserve(n);
  t.reserve(n);
  p.reserve(n);
}

void EventBuffer::append(const EventBuffer& other) {
  append(other, 0, other.size());
}

void EventBuffer::append(const EventBuffer& other, size_t begin, size_t end) {
  if (begin > end || end > other.size())
    throw std::out_of_range("EventBuffer::append: range [" + std::to_string(begin) + ", " +
                            std::to_string(end) + ") outside " + std::to_string(other.size()));
  const size_t n0 = size();
  if (!geometry.known()) geometry = other.geometry;
  x.insert(x.end(), other.x.begin() + begin, other.x.begin() + end);
  y.insert(y.end(), other.y.begin() + begin, other.y.begin() + end);
  t.insert(t.end(), other.t.begin() + begin, other.t.begin() + end);
  p.insert(p.end(), other.p.begin() + begin, other.p.begin() + end);
  // Optional columns: keep them when either side has them, padding the other side with
  // "unknown" so that every column stays [N].
  if (other.has_labels() || has_labels()) {
    label.resize(n0, kLabelUnknown);
    if (other.has_labels())
      label.insert(label.end(), other.label.begin() + begin, other.label.begin() + end);
    else
      label.resize(size(), kLabelUnknown);
  }
  if (other.has_probability() || has_probability()) {
    prob.resize(n0, 0.0f);
    if (other.has_probability())
      prob.insert(prob.end(), other.prob.begin() + begin, other.prob.begin() + end);
    else
      prob.resize(size(), 0.0f);
  }
}

EventBuffer EventBuffer::slice(size_t begin, size_t end) const {
  EventBuffer out;
  out.geometry = geometry;
  out.append(*this, begin, end);
  return out;
}

EventBuffer EventBuffer::select(const std::vector<uint8_t>& mask) const {
  if (mask.size() != size())
    throw std::invalid_argument("EventBuffer::select: mask has " + std::to_string(mask.size()) +
                                " entries, buffer has " + std::to_string(size()) + " events");
  EventBuffer out;
  out.geometry = geometry;
  for (size_t i = 0; i < size(); ++i) {
    if (!mask[i]) continue;
    out.push_back(x[i], y[i], t[i], p[i]);
    if (has_labels()) out.label.push_back(label[i]);
    if (has_probability()) out.prob.push_back(prob[i]);
  }
  return out;
}

EventBuffer EventBuffer::gather(const std::vector<size_t>& rows) const {
  EventBuffer out;
  out.geometry = geometry;
  out.resize_events(rows.size());
  if (has_labels()) out.label.resize(rows.size());
  if (has_probability()) out.prob.resize(rows.size());
  for (size_t k = 0; k < rows.size(); ++k) {
    const size_t i = rows[k];
    if (i >= size())
      throw std::invalid_argument("EventBuffer::gather: row " + std::to_string(i) +
                                  " of a buffer of " + std::to_string(size()) + " events");
    out.x[k] = x[i];
    out.y[k] = y[i];
    out.t[k] = t[i];
    out.p[k] = p[i];
    if (has_labels()) out.label[k] = label[i];
    if (has_probability()) out.prob[k] = prob[i];
  }
  return out;
}

void EventBuffer::sort_by_time() {
  if (is_time_sorted()) return;
  std::vector<size_t> rows(size());
  std::iota(rows.begin(), rows.end(), size_t(0));
  std::stable_sort(rows.begin(), rows.end(), [&](size_t a, size_t b) { return t[a] < t[b]; });
  *this = gather(rows);
}

bool EventBuffer::is_time_sorted() const {
  return std::is_sorted(t.begin(), t.end());
}

void EventBuffer::validate() const {
  const size_t n = size();
  if (x.size() != n || y.size() != n || p.size() != n)
    throw std::invalid_argument("EventBuffer: column sizes differ (x " + std::to_string(x.size()) +
                                ", y " + std::to_string(y.size()) + ", t " + std::to_string(n) +
                                ", p " + std::to_string(p.size()) + ")");
  if (has_labels() && label.size() != n)
    throw std::invalid_argument("EventBuffer: label has " + std::to_string(label.size()) +
                                " entries, expected " + std::to_string(n));
  if (has_probability() && prob.size() != n)
    throw std::invalid_argument("EventBuffer: prob has " + std::to_string(prob.size()) +
                                " entries, expected " + std::to_string(n));
  for (size_t i = 0; i < n; ++i) {
    if (p[i] > 1)
      throw std::invalid_argument("EventBuffer: event " + std::to_string(i) + ": polarity " +
                                  std::to_string(p[i]) + ", expected 0 or 1");
    if (geometry.known() && (x[i] >= geometry.width || y[i] >= geometry.height))
      throw std::invalid_argument("EventBuffer: event " + std::to_string(i) + ": (x, y) = (" +
                                  std::to_string(x[i]) + ", " + std::to_string(y[i]) +
                                  ") outside the " + std::to_string(geometry.width) + "x" +
                                  std::to_string(geometry.height) + " sensor");
    if (has_labels() && (label[i] < -1 || label[i] > 1))
      throw std::invalid_argument("EventBuffer: event " + std::to_string(i) + ": label " +
                                  std::to_string(label[i]) + ", expected -1, 0 or 1");
  }
}

Geometry EventBuffer::geometry_or_extent() const {
  if (geometry.known()) return geometry;
  Geometry g;
  for (size_t i = 0; i < size(); ++i) {
    g.width = std::max(g.width, int(x[i]) + 1);
    g.height = std::max(g.height, int(y[i]) + 1);
  }
  return g;
}

void EventStats::add(const EventBuffer& c) {
  for (size_t i = 0; i < c.size(); ++i) {
    const int64_t ti = c.t[i];
    if (count == 0) {
      t_first = t_min = t_max = ti;
    } else {
      if (have_last_ && ti < t_last) time_sorted = false;
      t_min = std::min(t_min, ti);
      t_max = std::max(t_max, ti);
    }
    t_last = ti;
    have_last_ = true;
    ++count;
    (c.p[i] ? on : off)++;
    x_max = std::max(x_max, c.x[i]);
    y_max = std::max(y_max, c.y[i]);
    const int8_t l = c.has_labels() ? c.label[i] : kLabelUnknown;
    (l == kLabelRain ? rain : l == kLabelBackground ? background : unknown)++;
  }
}

}  // namespace premamba
