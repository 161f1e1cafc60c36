// premamba convert IN OUT: any readable format to any writable one, streaming chunk by chunk.
#include <fmt/format.h>

#include <limits>

#include "cli/common.hpp"

namespace premamba::cli {

namespace {
/// Labels that the output format cannot hold are dropped: said on stderr, not silently.
void warn_if_labels_dropped(uint64_t labelled, const std::string& dst, const WriteOptions& wo) {
  const Format f = wo.format == Format::Auto ? format_from_extension(dst) : wo.format;
  if (labelled && wo.write_labels && !format_stores_labels(f))
    fmt::print(stderr,
               "premamba: warning: {} has no label column: the labels of {} events were not "
               "written (npz, npy, csv/txt and HDF5 keep them; --no-labels silences this)\n",
               dst, labelled);
}
}  // namespace

void register_convert(CLI::App& app, Command& run) {
  auto* cmd =
      app.add_subcommand("convert", "convert between event formats (chosen by extension or --to)");
  auto in = std::make_shared<InputFlags>();
  auto src = std::make_shared<std::string>();
  auto dst = std::make_shared<std::string>();
  auto to = std::make_shared<std::string>("auto");
  auto stored = std::make_shared<bool>(false);
  auto no_labels = std::make_shared<bool>(false);
  auto text_time = std::make_shared<std::string>("us");
  auto quiet = std::make_shared<bool>(false);
  auto aedat = std::make_shared<std::string>("lz4");
  auto sort = std::make_shared<bool>(false);
  auto rebase = std::make_shared<bool>(false);
  cmd->add_option("IN", *src, "input event file")->required();
  cmd->add_option("OUT", *dst, "output event file")->required();
  in->add_to(*cmd);
  cmd->add_option("--to", *to, "output format (default: by OUT's extension; .raw = EVT3)")
      ->capture_default_str();
  cmd->add_flag("--stored", *stored,
                "npz: no compression (numpy savez instead of savez_compressed)");
  cmd->add_flag("--no-labels", *no_labels, "drop the label column");
  cmd->add_option("--text-time", *text_time, "text output time unit: us (integer) or s (float)")
      ->capture_default_str();
  cmd->add_option("--aedat-compression", *aedat,
                  "AEDAT 4 output: none, lz4, lz4-high, zstd, zstd-high")
      ->capture_default_str();
  cmd->add_flag("--sort", *sort,
                "sort the events by time (stable; reads the whole input into memory)");
  cmd->add_flag("--rebase", *rebase,
                "shift the times so that the first event is at t = 0 (RAW EVT 2 / 3 count time "
                "from 0: times such as epoch microseconds would need gigabytes of padding)");
  cmd->add_flag("-q,--quiet", *quiet, "no progress line");
  cmd->callback([=, &run] {
    run = [=] {
      const ReadOptions ro = in->options();
      refuse_output_over_input(*src, *dst);
      std::FILE* report = is_standard_stream(*dst) ? stderr : stdout;  // stdout: the events
      auto reader = open_reader(*src, ro);
      WriteOptions wo;
      wo.format = parse_format(*to);
      wo.compress = !*stored;
      wo.write_labels = !*no_labels;
      wo.text_time_unit = parse_time_unit(*text_time);
      static const char* kAedat[] = {"none", "lz4", "lz4-high", "zstd", "zstd-high"};
      wo.aedat4_compression = -1;
      for (int k = 0; k < 5; ++k)
        if (*aedat == kAedat[k]) wo.aedat4_compression = k;
      if (wo.aedat4_compression < 0)
        throw std::invalid_argument("--aedat-compression '" + *aedat +
                                    "' (expected none, lz4, lz4-high, zstd or zstd-high)");
      EventBuffer chunk;
      uint64_t n = 0;
      // --rebase: t -= the first event's time (saturating: a shift never wraps a time around).
      bool have_shift = false;
      int64_t shift = 0;
      const auto rebase_times = [&](EventBuffer& ev) {
        if (!*rebase || ev.empty()) return;
        if (!have_shift) shift = ev.t[0], have_shift = true;
        for (int64_t& t : ev.t)
          t = shift > 0 && t < std::numeric_limits<int64_t>::min() + shift
                  ? std::numeric_limits<int64_t>::min()
              : shift < 0 && t > std::numeric_limits<int64_t>::max() + shift
                  ? std::numeric_limits<int64_t>::max()
                  : t - shift;
      };
      const auto say_shift = [&] {
        if (have_shift && !*quiet)
          fmt::print(report, "times shifted by {} us (--rebase)\n", -shift);
      };
      if (*sort) {
        EventBuffer all = read_events(*src, ro);
        all.sort_by_time();
        rebase_times(all);
        const Geometry g = all.geometry_or_extent();
        auto writer = open_writer(*dst, g.known() ? g : Geometry{1, 1}, wo);
        writer->write(all);
        writer->close();
        if (!*quiet) fmt::print(report, "{} events (sorted by time) -> {}\n", all.size(), *dst);
        say_shift();
        warn_if_labels_dropped(all.has_labels() ? all.size() : 0, *dst, wo);
        return 0;
      }
      Progress prog("converting", stderr_is_terminal() && !*quiet);
      // Geometry: the input's, else (text, npy, DSEC without attributes) the extent of all
      // events, found by a first pass, since the writer of a RAW or AEDAT file needs it upfront.
      Geometry g = reader->info().geometry;
      if (!g.known()) {
        if (is_standard_stream(*src))
          throw std::invalid_argument(
              "standard input: its events carry no geometry (text, npy): give --geometry WxH "
              "(a stream cannot be read twice to find their extent)");
        auto scan = open_reader(*src, ro);
        EventStats st;
        while (scan->read_chunk(chunk, kChunkEvents)) st.add(chunk);
        if (st.count) g = {st.x_max + 1, st.y_max + 1};
      }
      std::unique_ptr<EventWriter> writer;
      uint64_t labelled = 0;  // events that carried labels
      while (reader->read_chunk(chunk, kChunkEvents)) {
        rebase_times(chunk);
        if (!writer) writer = open_writer(*dst, g, wo);
        writer->write(chunk);
        n += chunk.size();
        if (chunk.has_labels()) labelled += chunk.size();
        prog.update(n, reader->progress());
      }
      if (!writer) writer = open_writer(*dst, g.known() ? g : Geometry{1, 1}, wo);
      writer->close();
      prog.done(n);
      if (!*quiet) fmt::print(report, "{} events -> {}\n", n, *dst);
      say_shift();
      warn_if_labels_dropped(labelled, *dst, wo);
      return 0;
    };
  });
}

}  // namespace premamba::cli
