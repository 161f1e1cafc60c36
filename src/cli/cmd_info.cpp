// premamba info FILE: format, geometry, count, time span, rate, polarity (and label) balance.
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "cli/common.hpp"

namespace premamba::cli {

void register_info(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand("info", "describe an event file");
  auto in = std::make_shared<InputFlags>();
  auto path = std::make_shared<std::string>();
  auto json = std::make_shared<bool>(false);
  cmd->add_option("FILE", *path, "event file")->required();
  cmd->add_flag("--json", *json, "print JSON instead of text");
  in->add_to(*cmd);
  cmd->callback([=, &run] {
    run = [=] {
      ReadOptions o = in->options();
      // (Standard input is sniffed by open_reader: it cannot be opened twice.)
      if (o.format == Format::Auto && !is_standard_stream(*path)) o.format = detect_format(*path);
      auto reader = open_reader(*path, o);
      o.format = reader->info().format;
      EventStats st;
      EventBuffer chunk;
      Progress prog("reading", stderr_is_terminal() && !*json);
      while (reader->read_chunk(chunk, kChunkEvents)) {
        st.add(chunk);
        prog.update(st.count, reader->progress());
      }
      prog.done(st.count);
      const StreamInfo& info = reader->info();
      Geometry g = info.geometry;
      const bool from_extent = !g.known();
      if (from_extent && st.count) g = {st.x_max + 1, st.y_max + 1};
      const double on_share = st.count ? double(st.on) / double(st.count) : 0.0;
      if (*json) {
        nlohmann::json j;
        j["file"] = *path;
        j["format"] = format_name(o.format);
        j["width"] = g.width;
        j["height"] = g.height;
        j["geometry_from_extent"] = from_extent;
        j["events"] = st.count;
        j["t_first_us"] = st.t_first;
        j["t_last_us"] = st.t_last;
        j["duration_s"] = st.duration_s();
        j["rate_events_per_s"] = st.rate_eps();
        j["on"] = st.on;
        j["off"] = st.off;
        j["time_sorted"] = st.time_sorted;
        if (st.rain + st.background) {
          j["rain"] = st.rain;
          j["background"] = st.background;
          j["unlabelled"] = st.unknown;
        }
        j["metadata"] = info.metadata;
        fmt::print("{}\n", j.dump(2));
        return 0;
      }
      fmt::print("file      {}\n", *path);
      fmt::print("format    {}\n", format_name(o.format));
      fmt::print("geometry  {}x{}{}\n", g.width, g.height,
                 from_extent ? " (from the events' extent; the file has none)" : "");
      fmt::print("events    {}\n", st.count);
      if (st.count) {
        fmt::print("time      {} us .. {} us ({})\n", st.t_min, st.t_max,
                   human_duration(st.duration_s()));
        fmt::print("rate      {}ev/s\n", human_count(st.rate_eps()));
        fmt::print("polarity  ON {} ({:.1f} %), OFF {} ({:.1f} %)\n", st.on, 100 * on_share, st.off,
                   100 * (1 - on_share));
        if (!st.time_sorted) fmt::print("order     NOT time-sorted\n");
        if (st.rain + st.background)
          fmt::print("labels    rain {} ({:.1f} %), background {}, unlabelled {}\n", st.rain,
                     100.0 * double(st.rain) / double(st.count), st.background, st.unknown);
      }
      for (const auto& [k, v] : info.metadata) fmt::print("  {:<16} {}\n", k, v);
      return 0;
    };
  });
}

}  // namespace premamba::cli
