"""premamba.Derainer against the CLI's derain on the same files, and its streaming contract."""

import threading

import numpy as np
import pytest

import premamba


@pytest.fixture(scope="module")
def street(samples):
    ev, info = premamba.read(samples / "rainy_street.raw")
    return ev[ev["t"] < ev["t"][0] + 1_200_000], info["sensor_size"]  # 12 windows


@pytest.mark.parametrize("mode", ["sliding", "chunked"])
def test_probabilities_equal_the_clis(street, cli, tmp_path, mode):
    ev, size = street
    src = tmp_path / "in.npz"
    premamba.write(src, ev, sensor_size=size)
    cli("derain", src, tmp_path / "clean.npz", "--mode", mode, "--probabilities",
        tmp_path / "p.npy", "-q")
    d = premamba.Derainer(mode=mode)
    prob = d.rain_probability(ev, size)
    assert prob.dtype == np.float32 and prob.shape == (len(ev),)
    cli_prob = np.load(tmp_path / "p.npy")
    np.testing.assert_array_equal(cli_prob["t"], ev["t"])
    np.testing.assert_array_equal(prob, cli_prob["prob"])
    # derain() is the CLI's output: the events predicted background.
    clean = d.derain(ev, size)
    cli_clean, _ = premamba.read(tmp_path / "clean.npz")
    for name in ("x", "y", "t", "p"):
        np.testing.assert_array_equal(clean[name], cli_clean[name])
    assert 0 < len(clean) < len(ev)
    rain = d.is_rain(ev, size)
    assert len(d.derain(ev, size, rain=True)) == rain.sum()
    assert len(clean) + rain.sum() == len(ev)
    # Under the fixed rule the decision is the probability against the threshold.
    fixed = premamba.Derainer(mode=mode, threshold=0.5, threshold_rule="fixed")
    np.testing.assert_array_equal(fixed.is_rain(ev, size), prob > 0.5)


def test_push_in_chunks_equals_the_whole(street):
    ev, size = street
    whole = premamba.Derainer().rain_probability(ev, size)
    d = premamba.Derainer(threshold=0.5, threshold_rule="fixed")
    parts = [d.push(ev[i:i + 7919], size) for i in range(0, len(ev), 7919)]
    parts.append(d.finish())
    got = np.concatenate(parts)
    assert got.dtype.names == ("x", "y", "t", "p", "label", "prob")
    np.testing.assert_array_equal(got["t"], ev["t"])
    np.testing.assert_array_equal(got["prob"], whole)
    np.testing.assert_array_equal(got["label"], (whole > 0.5).astype(np.int8))
    assert d.events_in == d.events_out == len(ev)


def test_threshold_moves_only_the_decision(street):
    ev, size = street
    low = premamba.Derainer(threshold=0.2)
    high = premamba.Derainer(threshold=0.8)
    np.testing.assert_array_equal(low.rain_probability(ev, size), high.rain_probability(ev, size))
    assert low.is_rain(ev, size).sum() > high.is_rain(ev, size).sum()


def test_a_calibrated_models_threshold_is_the_default(street, cli, samples, tmp_path):
    ev, size = street
    cal = tmp_path / "cal.pth"
    cli("calibrate", "-q", "--limit", "1", "--threshold", "0.25", "--min-sr", "0", "--rule",
        "fixed", samples / "rainy_street_labelled.npz", "--out", cal)
    plain = premamba.Derainer()  # the shipped model is calibrated: its threshold is the default
    assert plain.options["model_threshold"] == 0.8
    assert plain.options["threshold"] == 0.8 and plain.options["threshold_rule"] == "adaptive"
    d = premamba.Derainer(model=cal)
    assert d.options["threshold"] == 0.25 and d.options["model_threshold"] == 0.25
    prob = d.rain_probability(ev, size)
    np.testing.assert_array_equal(d.is_rain(ev, size), prob > 0.25)
    assert premamba.Derainer(model=cal, threshold=0.5).options["threshold"] == 0.5
    # The adaptive rule: each window's cut rises to its mean probability (one window here).
    assert d.options["threshold_rule"] == "fixed"
    a = premamba.Derainer(model=cal, threshold=0.05, threshold_rule="adaptive")
    assert a.options["threshold_rule"] == "adaptive"
    prob = a.rain_probability(ev[ev["t"] < ev["t"][0] + 100000], size)
    cut = max(0.05, min(float(prob.astype(np.float64).mean()), 0.9))
    np.testing.assert_array_equal(a.is_rain(ev[ev["t"] < ev["t"][0] + 100000], size), prob > cut)
    assert cut > 0.05


def test_options_are_checked_before_the_model_is_read(tmp_path):
    with pytest.raises(ValueError, match="threshold"):
        premamba.Derainer(threshold=1.5)
    with pytest.raises(ValueError, match="windows"):
        premamba.Derainer(windows=0)
    with pytest.raises(ValueError, match="mode"):
        premamba.Derainer(mode="sideways")
    with pytest.raises(ValueError, match="threshold_rule"):
        premamba.Derainer(threshold_rule="sometimes")
    with pytest.raises(ValueError, match="precision"):
        premamba.Derainer(precision="float16")
    bad = tmp_path / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(OSError, match="bad.pth"):
        premamba.Derainer(model=bad)


def test_streams_refuse_time_going_back_and_mixing(street):
    ev, size = street
    d = premamba.Derainer()
    d.push(ev[1000:2000], size)
    with pytest.raises(ValueError):
        d.push(ev[:1000], size)
    with pytest.raises(ValueError, match="in progress"):
        d.rain_probability(ev, size)


def test_the_gil_is_released_while_the_network_runs(street):
    ev, size = street
    d = premamba.Derainer()
    done = threading.Event()
    worker = threading.Thread(target=lambda: (d.rain_probability(ev, size), done.set()))
    ticks = 0
    worker.start()
    while not done.is_set():
        ticks += 1
    worker.join()
    # A call holding the GIL would leave this loop a few switch intervals at most.
    assert ticks > 100000


def test_the_example_derains_and_draws(street, tmp_path):
    import os
    import subprocess
    import sys

    ev, size = street
    premamba.write(tmp_path / "in.raw", ev, sensor_size=size)
    example = os.path.join(os.path.dirname(__file__), "..", "..", "examples",
                           "derain_recording.py")
    r = subprocess.run([sys.executable, example, tmp_path / "in.raw", tmp_path / "clean.aedat4",
                        tmp_path / "ba.png"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    clean, info = premamba.read(tmp_path / "clean.aedat4")
    expected = premamba.Derainer().derain(ev, size)
    np.testing.assert_array_equal(clean["t"], expected["t"])
    picture = premamba.read_png(tmp_path / "ba.png")
    assert picture.shape == (2 * 260, 3 * 2 * 346 + 16, 3)
