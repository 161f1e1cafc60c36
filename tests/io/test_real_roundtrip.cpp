// Every writer on the real recordings of ../shared/data/real (issue 14, item 24: no writer was
// round-tripped on real data, and EVT 2 and HDF5 had no real-data test at all): each recording is
// read, written in every format that can hold it, read back and compared event by event; a
// format that cannot hold it must refuse with the reason rather than write something else.
#include <gtest/gtest.h>

#include <filesystem>
#include <string>

#include "premamba/io.hpp"
#include "test_support.hpp"

using namespace premamba;
using namespace premamba::testing;

TEST(RealRoundTrip, EveryWriterKeepsEveryEventOfEveryRecording) {
  TempDir dir;
  for (const char* rec : {"evt3_1280x720.raw", "evt3_pedestrians.raw", "ncars_sample.dat",
                          "dvxplorer_320x240.aedat4"}) {
    ASSERT_TRUE(std::filesystem::exists(real_data(rec))) << "missing shared data " << rec;
    const EventBuffer ev = read_events(real_data(rec));
    ASSERT_GT(ev.size(), 1000u) << rec;
    EventStats st;
    st.add(ev);
    const bool epoch_times = st.t_last >= (int64_t(1) << 32);  // DVXplorer: epoch microseconds
    const struct {
      const char* name;
      Format format;
      bool holds;  // can the format hold this recording's times?
    } outputs[] = {{"o.npz", Format::Npz, true},         {"o.npy", Format::Npy, true},
                   {"o.txt", Format::Text, true},        {"o.csv", Format::Text, true},
                   {"o2.raw", Format::Evt2, true},       {"o3.raw", Format::Evt3, !epoch_times},
                   {"o.dat", Format::Dat, !epoch_times}, {"o.aedat4", Format::Aedat4, true},
                   {"o.h5", Format::Hdf5, true}};
    for (const auto& out : outputs) {
      SCOPED_TRACE(std::string(rec) + " -> " + out.name);
      WriteOptions wo;
      wo.format = out.format;
      const std::string path = dir.file(out.name);
      if (!out.holds) {
        EXPECT_THROW(write_events(path, ev, wo), std::invalid_argument);
        EXPECT_FALSE(std::filesystem::exists(path));
        continue;
      }
      write_events(path, ev, wo);
      ReadOptions ro;
      ro.format = out.format;
      ro.geometry = ev.geometry;  // text and npy keep no geometry
      const EventBuffer back = read_events(path, ro);
      EXPECT_EQ(back.geometry, ev.geometry);
      expect_same_events(back, ev);
      std::filesystem::remove(path);
    }
  }
}
