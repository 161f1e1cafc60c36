// Plots drawn into images: text, line plots, bar charts land where the data says.
#include <gtest/gtest.h>

#include "premamba/viz.hpp"

using namespace premamba;

namespace {
size_t count(const Image& img, Rgb c, int x0 = 0, int y0 = 0, int x1 = -1, int y1 = -1) {
  if (x1 < 0) x1 = img.width;
  if (y1 < 0) y1 = img.height;
  size_t n = 0;
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) n += img.at(x, y) == c;
  return n;
}
}  // namespace

TEST(Plot, TextDrawsItsGlyphsAndSkipsUnknownCharacters) {
  Image img(40, 10, Rgb{255, 255, 255});
  const Rgb ink{0, 0, 0};
  draw_text(img, 0, 0, "1", ink);
  EXPECT_EQ(count(img, ink), 10u);  // the glyph '1' has 10 pixels set
  Image blank(40, 10, Rgb{255, 255, 255});
  draw_text(blank, 0, 0, " ~", ink);
  EXPECT_EQ(count(blank, ink), 0u);
  EXPECT_EQ(text_width("abc"), 18);
  Image big(40, 20, Rgb{255, 255, 255});
  draw_text(big, 0, 0, "1", ink, 2);
  EXPECT_EQ(count(big, ink), 40u);
}

TEST(Plot, LinePlotPutsTheSeriesOnTheDiagonal) {
  PlotOptions o;
  o.title = "ROC";
  const Rgb c = series_colour(0);
  const Image img = line_plot({PlotSeries{"diag", c, {0, 0.5, 1}, {0, 0.5, 1}, true}}, o);
  ASSERT_EQ(img.width, o.width);
  // The plot area spans x in [70, width - 20], y in [36, height - 50]: its centre is on the line.
  const int cx = (70 + o.width - 20) / 2, cy = (36 + o.height - 50) / 2;
  EXPECT_GT(count(img, c, cx - 3, cy - 3, cx + 4, cy + 4), 0u);
  // Top left and bottom right of the plot area stay clear of it.
  EXPECT_EQ(count(img, c, 80, 60, 120, 100), 0u);
  EXPECT_EQ(count(img, c, o.width - 80, o.height - 100, o.width - 40, o.height - 60), 0u);
}

TEST(Plot, BarHeightsFollowTheValues) {
  PlotOptions o;
  const Image img = bar_chart({"a", "b"}, {BarGroup{"g", {1.0, 0.25}}}, o);
  const Rgb a = series_colour(0), b = series_colour(1);
  const int bottom = o.height - 50 - 2, top = 36;
  const int xa = 70 + int((o.width - 90) * 0.3), xb = 70 + int((o.width - 90) * 0.7);
  EXPECT_TRUE(img.at(xa, top + 5) == a);  // the full bar reaches the top
  EXPECT_TRUE(img.at(xb, bottom) == b);
  const int quarter = bottom - (bottom - top) / 4;
  EXPECT_TRUE(img.at(xb, quarter + 5) == b);
  EXPECT_FALSE(img.at(xb, quarter - 10) == b);  // and the quarter one stops at a quarter
}
