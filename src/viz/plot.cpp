// Line plots and bar charts into an Image (premamba eval's ROC curves and DA bars), with a
// built-in 5x7 bitmap font: no plotting or font library needed.
#include <algorithm>
#include <cmath>
#include <cstdio>

#include "premamba/viz.hpp"

namespace premamba {

namespace {

// 5x7 glyphs, one byte per row (bit 4 = leftmost column), for the characters plots use.
struct Glyph {
  char c;
  uint8_t rows[7];
};
constexpr Glyph kFont[] = {
    {'0', {0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E}},
    {'1', {0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E}},
    {'2', {0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F}},
    {'3', {0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E}},
    {'4', {0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02}},
    {'5', {0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E}},
    {'6', {0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E}},
    {'7', {0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08}},
    {'8', {0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E}},
    {'9', {0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C}},
    {'A', {0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11}},
    {'B', {0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E}},
    {'C', {0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E}},
    {'D', {0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C}},
    {'E', {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F}},
    {'F', {0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10}},
    {'G', {0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F}},
    {'H', {0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11}},
    {'I', {0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E}},
    {'J', {0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C}},
    {'K', {0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11}},
    {'L', {0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F}},
    {'M', {0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11}},
    {'N', {0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11}},
    {'O', {0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E}},
    {'P', {0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10}},
    {'Q', {0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D}},
    {'R', {0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11}},
    {'S', {0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E}},
    {'T', {0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04}},
    {'U', {0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E}},
    {'V', {0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04}},
    {'W', {0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A}},
    {'X', {0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11}},
    {'Y', {0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04}},
    {'Z', {0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F}},
    {'.', {0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C}},
    {',', {0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08}},
    {'-', {0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00}},
    {'+', {0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00}},
    {'/', {0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00}},
    {'%', {0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03}},
    {'(', {0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02}},
    {')', {0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08}},
    {':', {0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00}},
    {'=', {0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00}},
    {'_', {0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F}},
    {'*', {0x00, 0x04, 0x15, 0x0E, 0x15, 0x04, 0x00}},
};

const uint8_t* glyph(char c) {
  if (c >= 'a' && c <= 'z') c = char(c - 'a' + 'A');
  for (const Glyph& g : kFont)
    if (g.c == c) return g.rows;
  return nullptr;  // space and anything else: blank
}

void put(Image& img, int x, int y, Rgb c) {
  if (x >= 0 && y >= 0 && x < img.width && y < img.height) img.set(x, y, c);
}

void line(Image& img, double x0, double y0, double x1, double y1, Rgb c, int thick = 1) {
  const int steps = int(std::max(std::fabs(x1 - x0), std::fabs(y1 - y0))) + 1;
  for (int s = 0; s <= steps; ++s) {
    const double u = double(s) / steps;
    const int x = int(std::lround(x0 + u * (x1 - x0))), y = int(std::lround(y0 + u * (y1 - y0)));
    for (int dy = -(thick / 2); dy <= thick / 2; ++dy)
      for (int dx = -(thick / 2); dx <= thick / 2; ++dx) put(img, x + dx, y + dy, c);
  }
}

void box(Image& img, int x0, int y0, int x1, int y1, Rgb c) {  // filled, inclusive
  for (int y = std::max(0, y0); y <= std::min(img.height - 1, y1); ++y)
    for (int x = std::max(0, x0); x <= std::min(img.width - 1, x1); ++x) img.set(x, y, c);
}

/// The plot frame: axes, ticks with labels, title, axis labels. Returns the data -> pixel maps.
struct Frame {
  int left = 70, right = 0, top = 36, bottom = 0;
  double xmin, xmax, ymin, ymax;
  double px(double x) const { return left + (x - xmin) / (xmax - xmin) * (right - left); }
  double py(double y) const { return bottom - (y - ymin) / (ymax - ymin) * (bottom - top); }
};

Frame draw_frame(Image& img, const PlotOptions& o, bool x_ticks) {
  Frame f;
  f.right = img.width - 20;
  f.bottom = img.height - 50;
  f.xmin = o.xmin;
  f.xmax = o.xmax > o.xmin ? o.xmax : o.xmin + 1;
  f.ymin = o.ymin;
  f.ymax = o.ymax > o.ymin ? o.ymax : o.ymin + 1;
  const Rgb ink{40, 40, 40}, grid{225, 225, 225};
  for (int k = 0; k <= 5; ++k) {
    const double y = f.ymin + (f.ymax - f.ymin) * k / 5.0;
    line(img, f.left, f.py(y), f.right, f.py(y), grid);
    char buf[32];
    std::snprintf(buf, sizeof buf, "%.2f", y);
    draw_text(img, f.left - 8 - text_width(buf), int(f.py(y)) - 3, buf, ink);
    if (x_ticks) {
      const double x = f.xmin + (f.xmax - f.xmin) * k / 5.0;
      line(img, f.px(x), f.top, f.px(x), f.bottom, grid);
      std::snprintf(buf, sizeof buf, "%.2f", x);
      draw_text(img, int(f.px(x)) - text_width(buf) / 2, f.bottom + 8, buf, ink);
    }
  }
  line(img, f.left, f.bottom, f.right, f.bottom, ink);
  line(img, f.left, f.top, f.left, f.bottom, ink);
  draw_text(img, (img.width - text_width(o.title, 2)) / 2, 10, o.title, ink, 2);
  draw_text(img, (f.left + f.right - text_width(o.xlabel)) / 2, img.height - 18, o.xlabel, ink);
  draw_text(img, 6, f.top - 14, o.ylabel, ink);
  return f;
}

void legend(Image& img, const Frame& f, const std::vector<std::string>& names,
            const std::vector<Rgb>& colours) {
  int y = f.top + 8;
  for (size_t i = 0; i < names.size(); ++i, y += 14) {
    const int x = f.right - 10 - text_width(names[i]) - 16;
    box(img, x, y, x + 9, y + 6, colours[i]);
    draw_text(img, x + 14, y, names[i], Rgb{40, 40, 40});
  }
}

}  // namespace

int text_width(const std::string& s, int scale) {
  return int(s.size()) * 6 * scale;
}

void draw_text(Image& img, int x, int y, const std::string& s, Rgb colour, int scale) {
  for (size_t k = 0; k < s.size(); ++k) {
    const uint8_t* g = glyph(s[k]);
    if (!g) continue;
    for (int r = 0; r < 7; ++r)
      for (int c = 0; c < 5; ++c)
        if (g[r] & (0x10 >> c))
          for (int sy = 0; sy < scale; ++sy)
            for (int sx = 0; sx < scale; ++sx)
              put(img, x + int(k) * 6 * scale + c * scale + sx, y + r * scale + sy, colour);
  }
}

Rgb series_colour(size_t i) {
  static const Rgb kColours[] = {{31, 119, 180},  {255, 127, 14}, {44, 160, 44},   {214, 39, 40},
                                 {148, 103, 189}, {140, 86, 75},  {227, 119, 194}, {127, 127, 127},
                                 {188, 189, 34},  {23, 190, 207}};
  return kColours[i % (sizeof kColours / sizeof kColours[0])];
}

Image line_plot(const std::vector<PlotSeries>& series, const PlotOptions& o) {
  Image img(o.width, o.height, Rgb{255, 255, 255});
  const Frame f = draw_frame(img, o, true);
  std::vector<std::string> names;
  std::vector<Rgb> colours;
  for (const PlotSeries& s : series) {
    for (size_t i = 0; i < s.x.size(); ++i) {
      const double x = f.px(s.x[i]), y = f.py(s.y[i]);
      if (s.line && i + 1 < s.x.size())
        line(img, x, y, f.px(s.x[i + 1]), f.py(s.y[i + 1]), s.colour, 2);
      const int m = s.line ? 2 : 5;  // lone points (an operating point) drawn larger
      box(img, int(x) - m, int(y) - m, int(x) + m, int(y) + m, s.colour);
    }
    names.push_back(s.name);
    colours.push_back(s.colour);
  }
  legend(img, f, names, colours);
  return img;
}

Image bar_chart(const std::vector<std::string>& series, const std::vector<BarGroup>& groups,
                const PlotOptions& o) {
  Image img(o.width, o.height, Rgb{255, 255, 255});
  const Frame f = draw_frame(img, o, false);
  const double gw = double(f.right - f.left) / double(std::max<size_t>(1, groups.size()));
  const double bw = gw * 0.8 / double(std::max<size_t>(1, series.size()));
  std::vector<Rgb> colours;
  for (size_t s = 0; s < series.size(); ++s) colours.push_back(series_colour(s));
  for (size_t g = 0; g < groups.size(); ++g) {
    const double x0 = f.left + gw * double(g) + gw * 0.1;
    for (size_t s = 0; s < groups[g].values.size() && s < series.size(); ++s) {
      const double v = std::clamp(groups[g].values[s], f.ymin, f.ymax);
      box(img, int(x0 + bw * double(s)), int(f.py(v)), int(x0 + bw * double(s + 1)) - 1,
          int(f.py(f.ymin)) - 1, colours[s]);
    }
    draw_text(img, int(x0 + gw * 0.4) - text_width(groups[g].label) / 2, f.bottom + 8,
              groups[g].label, Rgb{40, 40, 40});
  }
  legend(img, f, series, colours);
  return img;
}

}  // namespace premamba
