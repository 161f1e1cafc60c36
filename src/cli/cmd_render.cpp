// premamba render IN OUT.png: accumulate time slices into event frames (polarity or label colours).
#include <fmt/format.h>

#include <cmath>

#include "cli/common.hpp"
#include "premamba/error.hpp"
#include "premamba/viz.hpp"

namespace premamba::cli {

void register_render(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("render", "draw a time slice of events as a PNG frame");
  auto in = std::make_shared<InputFlags>();
  auto src = std::make_shared<std::string>();
  auto dst = std::make_shared<std::string>();
  auto from = std::make_shared<std::string>("0");
  auto duration = std::make_shared<std::string>("33ms");
  auto grid = std::make_shared<int>(1);
  auto columns = std::make_shared<int>(0);
  auto scale = std::make_shared<int>(1);
  auto dark = std::make_shared<bool>(false);
  auto colour = std::make_shared<std::string>("auto");
  cmd->add_option("IN", *src, "input event file")->required();
  cmd->add_option("OUT", *dst, "output PNG")->required();
  in->add_to(*cmd);
  cmd->add_option("--from", *from,
                  "slice start after the first event (e.g. 250ms; bare numbers are us)")
      ->capture_default_str();
  cmd->add_option("--duration", *duration, "slice length (e.g. 33ms, 0.1s)")->capture_default_str();
  cmd->add_option("--grid", *grid, "number of consecutive slices, tiled")->capture_default_str();
  cmd->add_option("--columns", *columns, "tiles per row (default: about square)");
  cmd->add_option("--scale", *scale, "integer upscaling")->capture_default_str();
  cmd->add_flag("--dark", *dark, "black background (default white)");
  cmd->add_option("--colour,--color", *colour,
                  "polarity, label, or auto (label when the file has labels)")
      ->capture_default_str();
  cmd->callback([=, &run] {
    run = [=] {
      const int64_t from_us = parse_duration_us(*from), dur_us = parse_duration_us(*duration);
      if (dur_us <= 0) throw std::invalid_argument("--duration must be positive");
      if (*grid < 1 || *grid > 1024) throw std::invalid_argument("--grid must be in 1..1024");
      if (*scale < 1 || *scale > 64) throw OptionError("scale", "must be in 1..64");
      // The picture's size from the geometry, checked before the events are read when the
      // header has it (issue 14, item 6: --grid 64 --scale 16 needed over 6 GB).
      const int cols = *columns > 0 ? *columns : int(std::ceil(std::sqrt(double(*grid))));
      const auto layout_for = [&](const Geometry& g) {
        const TileLayout l =
            tile_layout(*grid, cols, int64_t(g.width) * *scale, int64_t(g.height) * *scale);
        if (l.width() * l.height() > kMaxImagePixels)
          throw OptionError(
              "scale", std::to_string(*scale) + " with --grid " + std::to_string(*grid) + " on a " +
                           std::to_string(g.width) + "x" + std::to_string(g.height) +
                           " sensor makes a picture of " + std::to_string(l.width()) + "x" +
                           std::to_string(l.height()) + " pixels (at most " +
                           std::to_string(kMaxImagePixels) + "): use a smaller --scale or --grid");
        return l;
      };
      auto reader = open_reader(*src, in->options());
      if (reader->info().geometry.known()) layout_for(reader->info().geometry);
      // Stream: keep only the events of [t0 + from, t0 + from + grid * duration).
      EventBuffer chunk, sel;
      bool have_t0 = false;
      int64_t t0 = 0;
      Geometry extent;
      while (reader->read_chunk(chunk, kChunkEvents)) {
        if (!have_t0 && !chunk.empty()) t0 = chunk.t[0], have_t0 = true;
        const int64_t a = t0 + from_us, b = a + *grid * dur_us;
        for (size_t i = 0; i < chunk.size(); ++i) {
          extent.width = std::max(extent.width, int(chunk.x[i]) + 1);
          extent.height = std::max(extent.height, int(chunk.y[i]) + 1);
          if (chunk.t[i] >= a && chunk.t[i] < b) sel.append(chunk, i, i + 1);
        }
      }
      Geometry g = reader->info().geometry.known() ? reader->info().geometry : extent;
      if (!g.known()) throw std::invalid_argument(*src + ": no events to render");
      RenderOptions ro;
      ro.dark = *dark;
      ro.scale = *scale;
      if (*colour == "label" || (*colour == "auto" && sel.has_labels()))
        ro.palette = Palette::Label;
      else if (*colour != "polarity" && *colour != "auto")
        throw std::invalid_argument("--colour '" + *colour +
                                    "' (expected polarity, label or auto)");
      // One tile at a time into the one picture: memory is the picture plus a tile.
      const TileLayout layout = layout_for(g);
      Image img(int(layout.width()), int(layout.height()), {128, 128, 128});
      size_t i = 0;
      for (int k = 0; k < *grid; ++k) {
        const int64_t end = t0 + from_us + (k + 1) * dur_us;
        const size_t b = i;
        while (i < sel.size() && sel.t[i] < end) ++i;
        place_tile(img, layout, k, render_frame(sel, b, i, g, ro));
      }
      write_png(*dst, img);
      fmt::print("{} events in {} slice(s) of {} -> {} ({}x{})\n", sel.size(), *grid,
                 human_duration(double(dur_us) * 1e-6), *dst, img.width, img.height);
      return 0;
    };
  });
}

}  // namespace premamba::cli
