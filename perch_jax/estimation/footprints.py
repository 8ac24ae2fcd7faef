"""Object footprints on the table: convex hulls of a resting model.

The grid's cells are chosen by how many observed points a footprint's disc holds
(``hypotheses``). Collisions between placed objects are tested in 3-D (``solids``): convex
footprints of non-convex objects overlap where the objects themselves do not (LM-O's annotated
watering can with its driller and its duck).

Shapes: N footprints of V = HULL_VERTICES vertices, (N, V, 2) float64 table-frame x-y (m).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull

from perch_jax.geometry.models import ObjectModel

HULL_VERTICES = 24


def hulls(model: ObjectModel, rest_T: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(len(yaws), HULL_VERTICES, 2) footprint polygons (table x-y, model origin at 0)."""
    v = model.mesh.vertices @ rest_T[:3, :3].T + rest_T[:3, 3]
    xy = v[:, :2]
    h = xy[ConvexHull(xy).vertices]
    if len(h) > HULL_VERTICES:
        h = h[np.linspace(0, len(h) - 1, HULL_VERTICES).round().astype(int)]
    h = np.concatenate([h, np.repeat(h[-1:], HULL_VERTICES - len(h), 0)])
    out = []
    for a in yaws:
        c, s = math.cos(a), math.sin(a)
        out.append(h @ np.array([[c, -s], [s, c]]).T)
    return np.stack(out)
