#include <algorithm>
#include <stdexcept>
#include <string>

#include "premamba/viz.hpp"

namespace premamba {

Image::Image(int w, int h, Rgb fill) : width(w), height(h), rgb(size_t(w) * size_t(h) * 3) {
  for (size_t i = 0; i < rgb.size(); i += 3) {
    rgb[i] = fill.r;
    rgb[i + 1] = fill.g;
    rgb[i + 2] = fill.b;
  }
}

PaletteColours palette_colours(bool dark) {
  PaletteColours c;
  if (dark) {
    c.background = {0, 0, 0};
    c.on = {80, 170, 255};
    c.off = {255, 90, 60};
    c.clean = {170, 170, 170};
  } else {
    c.background = {255, 255, 255};
    c.on = {30, 90, 220};
    c.off = {220, 50, 40};
    c.clean = {100, 100, 100};
  }
  c.rain = {0, 200, 255};
  c.unknown = {230, 180, 0};
  return c;
}

Image render_frame(const EventBuffer& ev, size_t begin, size_t end, const Geometry& g,
                   const RenderOptions& opt) {
  if (!g.known()) throw std::invalid_argument("render_frame: unknown sensor geometry");
  if (opt.scale < 1 || opt.scale > 64)
    throw std::invalid_argument("render scale must be in [1, 64], got " +
                                std::to_string(opt.scale));
  if (begin > end || end > ev.size()) throw std::out_of_range("render_frame: bad event range");
  const PaletteColours c = palette_colours(opt.dark);
  const int s = opt.scale;
  Image img(g.width * s, g.height * s, c.background);
  // Label palette: draw background events first so that rain stays visible on top.
  for (int pass = 0; pass < (opt.palette == Palette::Label ? 2 : 1); ++pass)
    for (size_t i = begin; i < end; ++i) {
      if (ev.x[i] >= g.width || ev.y[i] >= g.height) continue;
      Rgb col;
      if (opt.palette == Palette::Polarity) {
        col = ev.p[i] ? c.on : c.off;
      } else {
        const int8_t l = ev.has_labels() ? ev.label[i] : kLabelUnknown;
        if ((l == kLabelRain) != (pass == 1)) continue;
        col = l == kLabelRain ? c.rain : l == kLabelBackground ? c.clean : c.unknown;
      }
      for (int dy = 0; dy < s; ++dy)
        for (int dx = 0; dx < s; ++dx) img.set(ev.x[i] * s + dx, ev.y[i] * s + dy, col);
    }
  return img;
}

Image tile_images(const std::vector<Image>& images, int columns, int gap, Rgb gap_colour) {
  if (images.empty()) throw std::invalid_argument("tile_images: no images");
  columns = std::max(1, std::min(columns, int(images.size())));
  const int rows = (int(images.size()) + columns - 1) / columns;
  const int w = images[0].width, h = images[0].height;
  for (const auto& im : images)
    if (im.width != w || im.height != h) throw std::invalid_argument("tile_images: sizes differ");
  Image out(columns * w + (columns - 1) * gap, rows * h + (rows - 1) * gap, gap_colour);
  for (size_t k = 0; k < images.size(); ++k) {
    const int ox = int(k % size_t(columns)) * (w + gap), oy = int(k / size_t(columns)) * (h + gap);
    for (int y = 0; y < h; ++y)
      std::copy_n(&images[k].rgb[3 * size_t(y) * size_t(w)], 3 * size_t(w),
                  &out.rgb[3 * ((size_t(oy) + size_t(y)) * size_t(out.width) + size_t(ox))]);
  }
  return out;
}

}  // namespace premamba
