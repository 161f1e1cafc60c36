// Event frames as pictures: accumulate a time slice into an RGB image, tile several, write PNG.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "premamba/events.hpp"

namespace premamba {

struct Rgb {
  uint8_t r = 0, g = 0, b = 0;
  bool operator==(const Rgb& o) const { return r == o.r && g == o.g && b == o.b; }
};

/// Largest picture premamba allocates: 2^26 pixels (192 MiB of RGB, e.g. 8192 x 8192), so that
/// options such as `render --grid 64 --scale 16` are refused instead of asking for gigabytes.
constexpr int64_t kMaxImagePixels = int64_t(1) << 26;

struct Image {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;  // [height, width, 3] row-major
  Image() = default;
  Image(int w, int h, Rgb fill);  // std::invalid_argument beyond kMaxImagePixels
  Rgb at(int x, int y) const {
    const size_t i = 3 * (size_t(y) * size_t(width) + size_t(x));
    return {rgb[i], rgb[i + 1], rgb[i + 2]};
  }
  void set(int x, int y, Rgb c) {
    const size_t i = 3 * (size_t(y) * size_t(width) + size_t(x));
    rgb[i] = c.r;
    rgb[i + 1] = c.g;
    rgb[i + 2] = c.b;
  }
};

enum class Palette {
  Polarity,  // ON / OFF in two colours (the last event at a pixel wins, as jAER / dv show it)
  Label,     // rain / background / unknown (rain drawn over background)
};

struct RenderOptions {
  Palette palette = Palette::Polarity;
  bool dark = false;  // black background instead of white
  int scale = 1;      // integer upscaling for small sensors
};

/// The colours a palette uses (documented in the README, asserted by tests).
struct PaletteColours {
  Rgb background, on, off, rain, clean, unknown;
};
PaletteColours palette_colours(bool dark);

/// Frame of events [begin, end) of `ev` on a `g` sensor.
Image render_frame(const EventBuffer& ev, size_t begin, size_t end, const Geometry& g,
                   const RenderOptions& opt = {});
/// Tiles images (same size) in rows of `columns`, separated by `gap` pixels of `gap_colour`.
Image tile_images(const std::vector<Image>& images, int columns, int gap = 4,
                  Rgb gap_colour = {128, 128, 128});
/// Where `count` tiles of tile_width x tile_height go in rows of `columns` (clamped to
/// 1..count), `gap` pixels apart: the output's size and each tile's corner. Sizes in 64 bits so
/// that a caller can check them against kMaxImagePixels before allocating anything.
struct TileLayout {
  int64_t count = 1, columns = 1, rows = 1, tile_width = 0, tile_height = 0, gap = 4;
  int64_t width() const { return columns * tile_width + (columns - 1) * gap; }
  int64_t height() const { return rows * tile_height + (rows - 1) * gap; }
  int64_t x(int64_t k) const { return (k % columns) * (tile_width + gap); }
  int64_t y(int64_t k) const { return (k / columns) * (tile_height + gap); }
};
TileLayout tile_layout(int64_t count, int64_t columns, int64_t tile_width, int64_t tile_height,
                       int64_t gap = 4);
/// Copies `tile` (layout-sized) into its place k of `out` (layout.width() x layout.height()).
void place_tile(Image& out, const TileLayout& layout, int64_t k, const Image& tile);
/// Writes an 8-bit RGB PNG via a temporary file renamed into place. Throws IoError.
void write_png(const std::string& path, const Image& img);
/// Reads an 8-bit RGB/RGBA/gray PNG (tests and later tools).
Image read_png(const std::string& path);

// Plots (premamba eval: ROC curves, DA per intensity), drawn with a built-in 5x7 font (digits,
// letters shown upper-case, . , - + / % ( ) : = _ *).
struct PlotOptions {
  int width = 720, height = 480;
  std::string title, xlabel, ylabel;
  double xmin = 0, xmax = 1, ymin = 0, ymax = 1;
};
struct PlotSeries {
  std::string name;
  Rgb colour;
  std::vector<double> x, y;
  bool line = true;  // false: markers only (an operating point)
};
struct BarGroup {
  std::string label;           // under the group ("50mm")
  std::vector<double> values;  // one bar per series
};
/// The i-th colour of the plots' palette (tab10).
Rgb series_colour(size_t i);
Image line_plot(const std::vector<PlotSeries>& series, const PlotOptions& opt);
Image bar_chart(const std::vector<std::string>& series, const std::vector<BarGroup>& groups,
                const PlotOptions& opt);
/// Text at (x, y) (top left), `scale` pixels per font pixel; width in pixels of a text.
void draw_text(Image& img, int x, int y, const std::string& text, Rgb colour, int scale = 1);
int text_width(const std::string& text, int scale = 1);

}  // namespace premamba
