"""premamba.read / open / write / Writer against the decoded references and the CLI."""

import numpy as np
import pytest

import premamba


def fields(a):
    return {name: a[name] for name in a.dtype.names}


def assert_same_events(a, b, with_label=False):
    assert len(a) == len(b)
    for name in ("x", "y", "t", "p") + (("label",) if with_label else ()):
        np.testing.assert_array_equal(a[name].astype(np.int64), b[name].astype(np.int64),
                                      err_msg=name)


def test_dtype_is_tonics_field_order(samples):
    ev, info = premamba.read(samples / "rainy_street.raw")
    assert ev.dtype.names == ("x", "y", "t", "p")
    assert ev.dtype == premamba.event_dtype()
    assert info["format"] == "evt3" and info["sensor_size"] == (346, 260)
    assert len(ev) > 100000 and set(np.unique(ev["p"])) == {0, 1}
    assert np.all(np.diff(ev["t"]) >= 0)


@pytest.mark.parametrize("name,rule", [("evt3_pedestrians", "expelliarmus"),
                                       ("evt3_1280x720", "expelliarmus"),
                                       ("ncars_sample", "openeb")])
def test_read_matches_the_decoded_reference(real, name, rule):
    src = real / (name + (".raw" if name.startswith("evt3") else ".dat"))
    ev, info = premamba.read(src, evt3_time=rule)
    ref = np.load(real / (name + ".npy"))
    assert_same_events(ev, ref)
    assert info["path"] == str(src)


def test_read_equals_the_cli_conversion(real, cli, tmp_path):
    src = real / "dvxplorer_320x240.aedat4"
    out = tmp_path / "cli.npy"
    cli("convert", src, out)
    ev, info = premamba.read(src)
    assert info["sensor_size"] == (320, 240) and info["format"] == "aedat4"
    assert_same_events(ev, np.load(out))


def test_open_streams_the_same_events_in_chunks(real):
    whole, _ = premamba.read(real / "dvxplorer_320x240.aedat4")
    sizes, parts = [], []
    with premamba.open(real / "dvxplorer_320x240.aedat4", chunk_events=10007) as r:
        assert r.info["sensor_size"] == (320, 240)
        for chunk in r:
            sizes.append(len(chunk))
            parts.append(chunk)
        assert r.progress == pytest.approx(1.0)
    assert max(sizes) <= 10007 and len(sizes) > 3
    assert_same_events(np.concatenate(parts), whole)
    with pytest.raises(ValueError, match="closed"):
        next(r)


@pytest.mark.parametrize("ext", ["npz", "npy", "txt", "csv", "raw", "dat", "aedat4", "h5"])
def test_write_then_read_round_trips_every_format(samples, tmp_path, ext):
    ev, info = premamba.read(samples / "rainy_street_labelled.npz")
    assert "label" in ev.dtype.names
    path = tmp_path / f"out.{ext}"
    premamba.write(path, ev, sensor_size=info["sensor_size"])
    back, binfo = premamba.read(path)
    keeps_labels = ext in ("npz", "npy", "txt", "csv", "h5")
    assert_same_events(back, ev, with_label=keeps_labels)
    assert binfo["sensor_size"] in (info["sensor_size"], None)


def test_write_accepts_tonic_arrays_with_other_dtypes_and_order(tmp_path):
    tonic = np.zeros(4, dtype=[("x", np.int16), ("y", np.int16), ("p", bool), ("t", np.int64)])
    tonic["x"] = [0, 5, 9, 3]
    tonic["y"] = [1, 2, 3, 4]
    tonic["p"] = [True, False, True, True]
    tonic["t"] = [10, 20, 30, 40]
    premamba.write(tmp_path / "t.npz", tonic, sensor_size=(10, 5, 2))
    back, info = premamba.read(tmp_path / "t.npz")
    assert info["sensor_size"] == (10, 5)
    np.testing.assert_array_equal(back["x"], tonic["x"])
    np.testing.assert_array_equal(back["p"], tonic["p"].astype(np.uint8))
    signed = tonic.copy().astype([("x", "i4"), ("y", "i4"), ("t", "i8"), ("p", "i1")])
    signed["p"] = [1, -1, 1, 1]  # EventRain-27K's -1 / +1
    premamba.write(tmp_path / "s.npy", signed)
    np.testing.assert_array_equal(premamba.read(tmp_path / "s.npy")[0]["p"], [1, 0, 1, 1])


def test_writer_streams_and_leaves_nothing_on_an_exception(samples, tmp_path):
    ev, info = premamba.read(samples / "rainy_street.raw")
    with premamba.Writer(tmp_path / "w.aedat4", info["sensor_size"]) as w:
        for i in range(0, len(ev), 30000):
            w.write(ev[i:i + 30000])
    assert_same_events(premamba.read(tmp_path / "w.aedat4")[0], ev)
    with pytest.raises(RuntimeError, match="stop"):
        with premamba.Writer(tmp_path / "x.raw", info["sensor_size"]) as w:
            w.write(ev[:1000])
            raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == [tmp_path / "w.aedat4"]


def test_bad_files_raise_oserror_naming_the_file_and_offset(samples, tmp_path):
    data = (samples / "rainy_street.raw").read_bytes()
    cut = tmp_path / "cut.aedat4"
    cut.write_bytes(b"#!AER-DAT4.0\r\n" + b"\x10\x00\x00\x00garbage")
    with pytest.raises(premamba.FormatError) as e:
        premamba.read(cut)
    assert isinstance(e.value, OSError)
    assert str(cut) in str(e.value) and "byte" in str(e.value)
    with pytest.raises(OSError, match="missing.raw"):
        premamba.read(tmp_path / "missing.raw")
    ev, info = premamba.read(samples / "rainy_street.raw")
    premamba.write(tmp_path / "whole.npz", ev, sensor_size=info["sensor_size"])
    half = tmp_path / "half.npz"
    half.write_bytes((tmp_path / "whole.npz").read_bytes()[:200000])
    with pytest.raises(premamba.FormatError, match="half.npz"):
        premamba.read(half)


def test_bad_arrays_and_arguments_raise_value_errors(tmp_path):
    with pytest.raises(TypeError, match="structured array"):
        premamba.write(tmp_path / "a.npz", [1, 2, 3])
    with pytest.raises(ValueError, match="no field 'p'"):
        premamba.write(tmp_path / "a.npz", np.zeros(3, dtype=[("x", "u2"), ("y", "u2"),
                                                              ("t", "i8")]))
    ev = np.zeros(3, dtype=premamba.event_dtype())
    ev["x"] = [1, 2, 400]
    with pytest.raises(ValueError, match="event 2: .*400"):
        premamba.write(tmp_path / "a.npz", ev, sensor_size=(346, 260))
    floats = np.zeros(2, dtype=[("x", "u2"), ("y", "u2"), ("t", "f8"), ("p", "u1")])
    with pytest.raises(ValueError, match="integer microseconds"):
        premamba.write(tmp_path / "a.npz", floats)
    pol = np.zeros(2, dtype=premamba.event_dtype())
    pol["p"] = [1, 3]
    with pytest.raises(ValueError, match=r"events\[1\]\.p = 3"):
        premamba.write(tmp_path / "a.npz", pol)
    with pytest.raises(ValueError, match="sensor_size"):
        premamba.write(tmp_path / "a.npz", pol, sensor_size=(0, 5))
    with pytest.raises(ValueError, match="format"):
        premamba.read(tmp_path / "a.npz", format="mp4")
    assert not any(tmp_path.iterdir())
