// premamba filter IN OUT --method M: classify every event with a classic denoiser (BAF, STCF,
// Knoise, Ynoise, TS, DWF, FWF) and write the kept (or removed, or all with labels) events,
// streaming chunk by chunk.
#include <fmt/format.h>

#include "cli/common.hpp"
#include "premamba/filters.hpp"

namespace premamba::cli {

namespace {

struct FilterFlags {
  InputFlags in;
  std::string src, dst, method, emit = "signal", to = "auto", polarity;
  int64_t dt_us = 0;
  int k = 0, radius = 0, window = 0;
  double threshold = 0;
  bool quiet = false, stored = false;
  CLI::Option *o_dt = nullptr, *o_k = nullptr, *o_thr = nullptr, *o_radius = nullptr,
              *o_window = nullptr;

  filters::FilterOptions options() const {
    filters::FilterOptions o;
    if (o_dt->count()) o.dt_us = dt_us;
    if (o_k->count()) o.k = k;
    if (o_thr->count()) o.threshold = threshold;
    if (o_radius->count()) o.radius = radius;
    if (o_window->count()) o.window = window;
    if (!polarity.empty()) {
      if (polarity != "match" && polarity != "ignore")
        throw std::invalid_argument("--polarity '" + polarity + "' (expected match or ignore)");
      o.match_polarity = polarity == "match";
    }
    return o;
  }
};

std::string methods_help() {
  std::string s = "denoiser:";
  for (const auto& m : filters::filter_method_infos()) {
    s += fmt::format("\n  {:<7} {} [{}]", m.name, m.title, m.defaults.to_string());
  }
  return s;
}

}  // namespace

void register_filter(CLI::App& app, Command& run) {
  auto* cmd = app.add_subcommand(
      "filter", "remove noise with a classic denoiser (baf, stcf, knoise, ynoise, ts, dwf, fwf)");
  auto f = std::make_shared<FilterFlags>();
  cmd->add_option("IN", f->src, "input event file")->required();
  cmd->add_option("OUT", f->dst, "output event file (format by extension, or --to)")->required();
  cmd->add_option("--method,-m", f->method, methods_help())->required();
  f->in.add_to(*cmd);
  f->o_dt = cmd->add_option("--dt-us", f->dt_us,
                            "correlation window in us (baf, stcf, knoise, ynoise) or decay "
                            "constant tau (ts)");
  f->o_k = cmd->add_option("--k", f->k, "minimum support (stcf, knoise, dwf, fwf)");
  f->o_thr =
      cmd->add_option("--threshold", f->threshold, "density (ynoise) or surface (ts) threshold");
  f->o_radius = cmd->add_option("--radius", f->radius,
                                "neighbourhood radius (square; dwf/fwf: L1 distance sigma)");
  f->o_window = cmd->add_option("--window", f->window, "FIFO length L (dwf, fwf)");
  cmd->add_option("--polarity", f->polarity,
                  "match or ignore the supporting events' polarity (default: the method's)");
  cmd->add_option("--emit", f->emit,
                  "signal (kept events), noise (removed events), or all (label 1 = removed, 0 "
                  "= kept)")
      ->capture_default_str();
  cmd->add_option("--to", f->to, "output format (default: by OUT's extension; .raw = EVT3)")
      ->capture_default_str();
  cmd->add_flag("--stored", f->stored, "npz: no compression");
  cmd->add_flag("-q,--quiet", f->quiet, "no progress line, no summary");
  cmd->callback([f, &run] {
    run = [f] {
      if (f->emit != "signal" && f->emit != "noise" && f->emit != "all")
        throw std::invalid_argument("--emit '" + f->emit + "' (expected signal, noise or all)");
      // Checks the method and its options before anything is read or written.
      const filters::FilterOptions fo = f->options();
      filters::make_filter(f->method, Geometry{1, 1}, fo);

      const ReadOptions ro = f->in.options();
      refuse_output_over_input(f->src, f->dst);
      auto reader = open_reader(f->src, ro);
      EventBuffer chunk;
      Geometry g = reader->info().geometry;
      if (!g.known()) {  // text, npy: the extent of all events (first pass)
        if (is_standard_stream(f->src))
          throw std::invalid_argument(
              "standard input: its events carry no geometry (text, npy): give --geometry WxH "
              "(a stream cannot be read twice to find their extent)");
        auto scan = open_reader(f->src, ro);
        EventStats st;
        while (scan->read_chunk(chunk, kChunkEvents)) st.add(chunk);
        g = st.count ? Geometry{st.x_max + 1, st.y_max + 1} : Geometry{1, 1};
      }
      auto filter = filters::make_filter(f->method, g, fo);
      WriteOptions wo;
      wo.format = parse_format(f->to);
      wo.compress = !f->stored;
      Progress prog("filtering", stderr_is_terminal() && !f->quiet);

      std::unique_ptr<EventWriter> writer;
      std::vector<uint8_t> keep, mask;
      uint64_t seen = 0, kept = 0, written = 0;
      Confusion scores;  // against the input's labels, where it has them
      while (reader->read_chunk(chunk, kChunkEvents)) {
        if (!writer) writer = open_writer(f->dst, g, wo);
        filter->classify(chunk, keep);
        const size_t n = chunk.size();
        if (chunk.has_labels()) {
          std::vector<uint8_t> removed(n);
          for (size_t i = 0; i < n; ++i) removed[i] = !keep[i];
          scores += confusion(chunk.label, removed);
        }
        size_t nk = 0;
        for (size_t i = 0; i < n; ++i) nk += keep[i];
        seen += n;
        kept += nk;
        if (f->emit == "all") {
          chunk.label.resize(n);
          chunk.prob.clear();
          for (size_t i = 0; i < n; ++i) chunk.label[i] = keep[i] ? kLabelBackground : kLabelRain;
          writer->write(chunk);
          written += n;
        } else {
          mask.resize(n);
          const uint8_t want = f->emit == "signal";
          for (size_t i = 0; i < n; ++i) mask[i] = keep[i] == want;
          EventBuffer sel = chunk.select(mask);
          sel.label.clear();  // the input's labels stay out of the output stream
          sel.prob.clear();
          writer->write(sel);
          written += sel.size();
        }
        prog.update(seen, reader->progress());
      }
      if (!writer) writer = open_writer(f->dst, g, wo);
      writer->close();
      prog.done(seen);
      if (!f->quiet) {
        std::FILE* report = is_standard_stream(f->dst) ? stderr : stdout;  // stdout: the events
        fmt::print(report,
                   "{}: {} events in, {} kept ({:.1f} %), {} removed; {} events ({}) -> {}\n",
                   filter->describe(), seen, kept, seen ? 100.0 * double(kept) / double(seen) : 0,
                   seen - kept, written, f->emit, f->dst);
        print_label_scores(scores, report);
      }
      return 0;
    };
  });
}

}  // namespace premamba::cli
