"""Observed tops: horizontal surfaces above the table that an object may rest on
(``stack_on_tops``; the hypotheses' grid gets a second layer there, hypotheses.py)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["tops"]

# Observed tops an object may rest on: at least 1.5 cm above the table, 10 points
# and 40 % of a cell's points above that height in one 5 mm slab.
TOP_MIN_HEIGHT = 0.015
TOP_BIN = 0.005
TOP_MIN_POINTS = 10
TOP_SHARE = 0.4


def tops(points: np.ndarray, cells: np.ndarray, radius: float) -> np.ndarray:
    """(C,) the height of an observed horizontal top per grid cell (NaN where none): something
    an object may rest on besides the table.

    Of the object points (P, 3, table frame) within ``radius`` of a cell in x-y and higher than
    TOP_MIN_HEIGHT, a top is the most populated TOP_BIN-high slab if it holds at least
    TOP_MIN_POINTS of them and TOP_SHARE of them (a vertical face spreads over many slabs; a
    horizontal face lies in one); its height is their median.
    """
    out = np.full(len(cells), np.nan)
    if len(points) == 0:
        return out
    kd = cKDTree(points[:, :2])
    for c, idx in enumerate(kd.query_ball_point(cells, radius)):
        z = points[idx, 2]
        z = z[z > TOP_MIN_HEIGHT]
        if len(z) < TOP_MIN_POINTS:
            continue
        b = np.floor(z / TOP_BIN).astype(int)
        vals, counts = np.unique(b, return_counts=True)
        k = int(np.argmax(counts))
        if counts[k] >= max(TOP_MIN_POINTS, TOP_SHARE * len(z)):
            out[c] = float(np.median(z[b == vals[k]]))
    return out
