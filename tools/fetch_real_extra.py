#!/usr/bin/env python3
"""Recreate data/real_extra/ (the eight real backgrounds of phase 3, docs/results.md) from the
public test files of event-camera libraries on GitHub.

  output                             source (repository: path)                            license
  prophesee_vga_person_evt3.raw      ros-event-camera/event_camera_py: tests/test_events_1.bag  Apache-2.0
                                     (the EVT3 payloads of its event_camera_msgs/EventPacket
                                     messages, concatenated, behind a Prophesee RAW header)
  prophesee_gen3_blob_evt2.raw       open-neuromorphic/expelliarmus: tests/sample-files/evt2_sample.raw
                                     (copied as is)                                       GPL-2.0
  prophesee_gen3_sparklers_evt2.raw  aestream/faery: tests/data/evt2.raw (copied as is)    LGPL-3.0
  dvs128_{stripes,garfield,flip,building}.npy
                                     uzh-rpg/rpg_event_lifetime: matlab/data/<name>.mat     GPL-3.0
                                     (MATLAB v5 `events`, columns x, y, p = -1/+1, t in us)
  atis_rotating.aedat4               aestream/faery: tests/data/dvs.es                     LGPL-3.0
                                     (Event Stream 2 DVS 320x240; the t = 0 start-up burst, 76,785
                                     events on distinct pixels, dropped; written by `premamba convert`)

Sources are read with `git show REV:path` from git dirs (--mirrors ROOT holding owner+name/repo
or owner+name/repo/.git, or --git owner/name=GITDIR), or from files extracted beforehand
(--src DIR holding DIR/owner/name/path). Tested at event_camera_py af175d2, expelliarmus 6ed9e41,
faery e701fd0, rpg_event_lifetime 8a0e745. Each output is written atomically, then read back
with `premamba info` and its event count and geometry checked against the table, so
build/premamba must exist (it also writes the aedat4). Only the standard library and numpy.
"""
import argparse
import bz2
import io
import json
import os
import struct
import subprocess
import sys
import tempfile
import zlib

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EVT3_BAG = ("ros-event-camera/event_camera_py", "tests/test_events_1.bag")
EXPELLIARMUS_EVT2 = ("open-neuromorphic/expelliarmus", "tests/sample-files/evt2_sample.raw")
FAERY_EVT2 = ("aestream/faery", "tests/data/evt2.raw")
FAERY_ES = ("aestream/faery", "tests/data/dvs.es")
LIFETIME = "uzh-rpg/rpg_event_lifetime"
# name -> (events, width, height), as in docs/results.md
EXPECTED = {
    "prophesee_vga_person_evt3.raw": (343474, 640, 480),
    "prophesee_gen3_blob_evt2.raw": (539481, 640, 480),
    "prophesee_gen3_sparklers_evt2.raw": (521252, 640, 480),
    "dvs128_stripes.npy": (340394, 128, 128),
    "dvs128_garfield.npy": (202235, 128, 128),
    "dvs128_flip.npy": (175136, 128, 128),
    "dvs128_building.npy": (115839, 128, 128),
    "atis_rotating.aedat4": (396440, 320, 240),
}
NPY_DTYPE = np.dtype([("t", "<i8"), ("x", "<i2"), ("y", "<i2"), ("p", "u1")])


class Sources:
    def __init__(self, args):
        self.src, self.rev, self.git = args.src, args.rev, dict(g.split("=", 1) for g in args.git)
        if args.mirrors:
            for repo in (EVT3_BAG[0], EXPELLIARMUS_EVT2[0], FAERY_ES[0], LIFETIME):
                base = os.path.join(args.mirrors, repo.replace("/", "+"), "repo")
                for d in (base, os.path.join(base, ".git")):
                    if repo not in self.git and os.path.isfile(os.path.join(d, "HEAD")):
                        self.git[repo] = d

    def read(self, repo, path):
        if repo in self.git:
            data = subprocess.run(["git", "--git-dir", self.git[repo], "show", f"{self.rev}:{path}"],
                                  check=True, stdout=subprocess.PIPE).stdout
        elif self.src:
            with open(os.path.join(self.src, repo, path), "rb") as f:
                data = f.read()
        else:
            sys.exit(f"no source for {repo} (give --mirrors, --git {repo}=GITDIR or --src DIR)")
        if data.startswith(b"version https://git-lfs"):
            sys.exit(f"{repo}: {path} is a Git LFS pointer, not the data")
        return data


def write_atomic(path, data):
    """Write bytes, or call data(tmp_path) to write the file, to a temporary then rename."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), prefix=os.path.basename(path) + ".tmp-")
    os.close(fd)
    try:
        if callable(data):
            data(tmp)
        else:
            with open(tmp, "wb") as f:
                f.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it 0600
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


# ---- ROS bag v2 -> EVT3 RAW -------------------------------------------------------------------

def bag_fields(buf):
    """The name=value fields of a rosbag header (each prefixed by its uint32 length)."""
    pos, fields = 0, {}
    while pos < len(buf):
        (n,) = struct.unpack_from("<I", buf, pos)
        key, val = buf[pos + 4:pos + 4 + n].split(b"=", 1)
        fields[key.decode()] = val
        pos += 4 + n
    return fields


def bag_records(buf, pos=0):
    """(header fields, data) of each record of a rosbag v2 byte range."""
    while pos < len(buf):
        (hlen,) = struct.unpack_from("<I", buf, pos)
        head = bag_fields(buf[pos + 4:pos + 4 + hlen])
        pos += 4 + hlen
        (dlen,) = struct.unpack_from("<I", buf, pos)
        yield head, buf[pos + 4:pos + 4 + dlen]
        pos += 4 + dlen


def ros_string(buf, pos):
    (n,) = struct.unpack_from("<I", buf, pos)
    return buf[pos + 4:pos + 4 + n], pos + 4 + n


def bag_to_evt3(bag):
    """Concatenate the `events` of the bag's EventPacket messages (file order) behind a header."""
    if not bag.startswith(b"#ROSBAG V2.0\n"):
        sys.exit("test_events_1.bag: not a rosbag v2")
    conns, payload, geometry, last_seq = {}, [], None, -1
    for head, data in bag_records(bag, 13):
        if head["op"] != b"\x05":  # chunks hold the connections and messages; skip the indexes
            continue
        comp = head["compression"]
        if comp == b"bz2":
            data = bz2.decompress(data)
        elif comp != b"none":
            sys.exit(f"test_events_1.bag: chunk compression {comp.decode()} not supported")
        for h, d in bag_records(data):
            if h["op"] == b"\x07":
                conns[h["conn"]] = bag_fields(d).get("type")
            elif h["op"] == b"\x02" and conns.get(h["conn"]) == b"event_camera_msgs/EventPacket":
                pos = 12  # std_msgs/Header: seq, stamp (sec, nsec), then frame_id
                _, pos = ros_string(d, pos)
                height, width, seq, _time_base = struct.unpack_from("<IIQQ", d, pos)
                encoding, pos = ros_string(d, pos + 24)
                events, _ = ros_string(d, pos + 1)  # past is_bigendian
                if encoding != b"evt3" or d[pos] != 0 or seq <= last_seq:
                    sys.exit(f"test_events_1.bag: packet {seq}: encoding {encoding}, "
                             f"big-endian {d[pos]}, after {last_seq}")
                if geometry not in (None, (width, height)):
                    sys.exit("test_events_1.bag: packets disagree on the geometry")
                geometry, last_seq = (width, height), seq
                payload.append(events)
    w, h = geometry
    header = (f"% evt 3.0\n% format EVT3;height={h};width={w}\n% geometry {w}x{h}\n"
              f"% source ros-event-camera/event_camera_py tests/test_events_1.bag\n% end\n")
    return header.encode() + b"".join(payload)


# ---- MATLAB v5 .mat -> .npy -------------------------------------------------------------------

MI_TYPES = {1: "i1", 2: "u1", 3: "<i2", 4: "<u2", 5: "<i4", 6: "<u4", 7: "<f4", 9: "<f8",
            12: "<i8", 13: "<u8"}


def mat_elements(buf):
    pos = 0
    while pos < len(buf):
        ty, n = struct.unpack_from("<II", buf, pos)
        if ty >> 16:  # small data element: size in the tag's upper half, data in its 4 bytes
            yield ty & 0xFFFF, buf[pos + 4:pos + 4 + (ty >> 16)]
            pos += 8
        else:
            yield ty, buf[pos + 8:pos + 8 + n]
            pos += 8 + (n + 7) // 8 * 8


def mat_variable(mat, want):
    """The real numeric matrix `want` of a MATLAB v5 file, as a float64 2-d array."""
    if not mat.startswith(b"MATLAB 5.0") or mat[126:128] != b"IM":
        sys.exit("expected a little-endian MATLAB 5.0 MAT-file")
    for ty, body in mat_elements(mat[128:]):
        if ty == 15:  # miCOMPRESSED: one zlib-compressed element
            ty, body = next(mat_elements(zlib.decompress(body)))
        if ty != 14:  # miMATRIX
            continue
        parts = list(mat_elements(body))
        flags = struct.unpack_from("<I", parts[0][1])[0]
        dims = np.frombuffer(parts[1][1], "<i4")
        if parts[2][1].decode() != want:
            continue
        if not 6 <= flags & 0xFF <= 15 or flags & 0x800 or len(dims) != 2:
            sys.exit(f"{want}: not a real numeric 2-d matrix")
        ty, data = parts[3]
        return np.frombuffer(data, MI_TYPES[ty]).astype(np.float64).reshape(dims[::-1]).T
    sys.exit(f"no variable {want}")


def npy_bytes(a):
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def to_npy(t, x, y, p):
    a = np.empty(len(t), NPY_DTYPE)
    a["t"], a["x"], a["y"], a["p"] = t, x, y, p
    return a


def lifetime_events(mat):
    m = mat_variable(mat, "events")  # columns x, y, polarity (-1/+1), t (us), 0-based pixels
    if m.shape[1] != 4 or not np.array_equal(m, np.round(m)):
        sys.exit("events: expected 4 integer columns")
    x, y, p, t = m.astype(np.int64).T
    if x.min() < 0 or x.max() > 127 or y.min() < 0 or y.max() > 127 or set(np.unique(p)) - {-1, 1}:
        sys.exit("events: pixels outside 0..127 or polarity not -1/+1")
    if np.any(np.diff(t) < 0):
        sys.exit("events: not time-sorted")
    return to_npy(t, x, y, (p > 0).astype(np.uint8))


# ---- Event Stream 2 (.es) DVS -> .npy ---------------------------------------------------------

def es_dvs_events(es):
    """Decode an Event Stream 2.x DVS file: per event one byte (t delta << 1 | polarity), then
    x, y as little-endian uint16; 0xFF adds 127 us to t, 0xFE is a reset (no event)."""
    if es[:12] != b"Event Stream" or es[12] != 2 or es[15] != 1:
        sys.exit(f"dvs.es: expected Event Stream 2.x of type DVS (1), got "
                 f"version {tuple(es[12:15])} type {es[15]}")
    width, height = struct.unpack_from("<HH", es, 16)
    pos, t, out, n = 20, 0, [], len(es)
    while pos < n:
        b = es[pos]
        if b == 0xFF:
            t, pos = t + 127, pos + 1
        elif b == 0xFE:
            pos += 1
        else:
            if pos + 5 > n:
                sys.exit("dvs.es: truncated last event")
            t += b >> 1
            x, y = struct.unpack_from("<HH", es, pos + 1)
            out.append((t, x, y, b & 1))
            pos += 5
    e = np.array(out, np.int64)
    if e[:, 1].max() >= width or e[:, 2].max() >= height:
        sys.exit("dvs.es: event outside the header's geometry")
    burst = int(np.argmax(e[:, 0] > 0))  # the start-up burst: all at t = 0, distinct pixels
    return to_npy(*e[burst:].T), (width, height), burst


# ---- main -------------------------------------------------------------------------------------

def premamba_info(premamba, path):
    r = subprocess.run([premamba, "info", "--json", path], check=True, stdout=subprocess.PIPE)
    j = json.loads(r.stdout)
    return j["events"], j["width"], j["height"], j["duration_s"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mirrors", help="root of git dirs ROOT/owner+name/repo[/.git]")
    ap.add_argument("--git", action="append", default=[], metavar="OWNER/NAME=GITDIR")
    ap.add_argument("--rev", default="HEAD", help="revision to read from the git dirs")
    ap.add_argument("--src", help="directory holding the source files as SRC/owner/name/path")
    ap.add_argument("--out", default=os.path.join(ROOT, "data", "real_extra"))
    ap.add_argument("--premamba", default=os.path.join(ROOT, "build", "premamba"))
    args = ap.parse_args()
    if not os.access(args.premamba, os.X_OK):  # it writes the aedat4 and reads every output back
        sys.exit(f"no {args.premamba}: build premamba first (scripts/setup.sh)")
    src = Sources(args)
    os.makedirs(args.out, exist_ok=True)
    def out(name):
        return os.path.join(args.out, name)

    write_atomic(out("prophesee_vga_person_evt3.raw"), bag_to_evt3(src.read(*EVT3_BAG)))
    for name, (repo, path) in (("prophesee_gen3_blob_evt2.raw", EXPELLIARMUS_EVT2),
                               ("prophesee_gen3_sparklers_evt2.raw", FAERY_EVT2)):
        write_atomic(out(name), src.read(repo, path))
    for scene in ("stripes", "garfield", "flip", "building"):
        ev = lifetime_events(src.read(LIFETIME, f"matlab/data/{scene}.mat"))
        write_atomic(out(f"dvs128_{scene}.npy"), npy_bytes(ev))
    ev, (w, h), burst = es_dvs_events(src.read(*FAERY_ES))
    print(f"dvs.es: dropped the t = 0 burst of {burst} events")
    with tempfile.TemporaryDirectory(dir=args.out) as tmp:
        npy = os.path.join(tmp, "atis_rotating.npy")
        np.save(npy, ev)
        write_atomic(out("atis_rotating.aedat4"), lambda p: subprocess.run(
            [args.premamba, "convert", "-q", "--geometry", f"{w}x{h}", "--to", "aedat4", npy, p],
            check=True))

    # Every output read back as premamba reads it, against the table.
    bad = 0
    for name, want in EXPECTED.items():
        n, w, h, dur = premamba_info(args.premamba, out(name))
        ok = (n, w, h) == want
        print(f"{name:36s} {n:>8d} events, {w}x{h}, {dur:.3f} s"
              + ("" if ok else f"  MISMATCH: expected {want[0]} events, {want[1]}x{want[2]}"))
        bad += not ok
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
