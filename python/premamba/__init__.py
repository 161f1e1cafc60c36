"""premamba: rain and snow removal for event-camera streams (PRE-Mamba in C++).

Events are numpy structured arrays in tonic's layout: fields ``x``, ``y`` (pixel), ``t``
(integer microseconds), ``p`` (1 = ON, 0 = OFF), plus ``label`` (-1 unknown, 0 background,
1 rain) and ``prob`` (rain probability) when present. A sensor size is ``(width, height)`` or
tonic's ``(width, height, 2)``.

    import premamba
    events, info = premamba.read("recording.raw")
    clean = premamba.Derainer().derain(events, info["sensor_size"])
    premamba.write("clean.aedat4", clean, sensor_size=info["sensor_size"])

Bad input raises ``premamba.FormatError`` (an ``OSError`` naming the file, the byte offset or
field, and what was expected), ``OSError`` for the operating system's failures and
``ValueError`` / ``TypeError`` for bad arguments. Work runs with the GIL released.
"""

from . import _premamba
from ._premamba import (
    Derainer,
    FormatError,
    IoError,
    Reader,
    Writer,
    default_model_path,
    formats,
    get_engine,
    get_num_threads,
    read,
    read_png,
    render,
    set_engine,
    set_num_threads,
    simulate,
    write,
    write_png,
)
from ._premamba import open  # noqa: A001 (premamba.open, as gzip.open)
from . import filters, metrics

__version__ = _premamba.__version__


def event_dtype(label=False, prob=False):
    """The dtype premamba hands out (and the cheapest to hand in)."""
    import numpy as np

    fields = [("x", "<u2"), ("y", "<u2"), ("t", "<i8"), ("p", "u1")]
    if label:
        fields.append(("label", "i1"))
    if prob:
        fields.append(("prob", "<f4"))
    return np.dtype(fields)


__all__ = [
    "Derainer", "FormatError", "IoError", "Reader", "Writer", "default_model_path",
    "event_dtype", "filters", "formats", "get_engine", "get_num_threads", "metrics", "open",
    "read", "read_png", "render", "set_engine", "set_num_threads", "simulate", "write",
    "write_png",
]
