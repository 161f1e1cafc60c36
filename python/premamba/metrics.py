"""The official deraining metrics (pointcept/engines/test.py): on one sample,
SR = kept background / background, NR = removed rain / rain (each 0 when the class is absent),
DA = (SR + NR) / 2. Events labelled -1 are ignored. The official figure over a dataset is the
mean of the per-sample scores (what ``premamba eval`` reports)."""

from . import _premamba


def sr_nr_da(labels, predictions):
    """(SR, NR, DA) of labels (-1 / 0 / 1) against predictions (1 / True = rain, removed)."""
    return _premamba.sr_nr_da(labels, predictions)


def score(labels, predictions):
    """sr, nr, da and the confusion counts (bg_kept, bg_removed, rain_kept, rain_removed,
    ignored) as a dict."""
    return _premamba.score(labels, predictions)


__all__ = ["score", "sr_nr_da"]
