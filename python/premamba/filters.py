"""The classic event denoisers PRE-Mamba is compared against: baf, stcf, knoise, ynoise, ts,
dwf, fwf (definitions and defaults: include/premamba/filters.hpp).

    f = premamba.filters.make("stcf", sensor_size, filter_time=2000, k=2)
    keep = f.classify(events)        # bool mask, True = signal (kept)
    clean = f.filter(events)         # the kept events

Filters are stateful and streaming: feed chunks in time order; ``reset()`` forgets the past.
"""

from . import _premamba

EventFilter = _premamba.EventFilter

# tonic's name for the correlation time (tonic.transforms.Denoise(filter_time=...)), microseconds.
_ALIASES = {"filter_time": "dt_us"}


def methods():
    """Every method: name, title, source, parameters and their defaults, score meaning."""
    return _premamba.filter_methods()


def make(name, sensor_size, **params):
    """A filter `name` for a sensor of `sensor_size`; params: dt_us (or filter_time), k,
    threshold, radius, window, match_polarity (those the method takes)."""
    resolved = {}
    for key, value in params.items():
        key = _ALIASES.get(key, key)
        if key in resolved:
            raise ValueError(f"parameter {key} given twice (filter_time is dt_us)")
        resolved[key] = value
    return _premamba.make_filter(name, sensor_size, resolved)


__all__ = ["EventFilter", "make", "methods"]
