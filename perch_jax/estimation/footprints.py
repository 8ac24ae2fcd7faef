"""Object footprints on the table: convex hulls of a resting model, and collision tests between them.

Successors whose footprint overlaps a placed object's by more than a tolerance, at overlapping
heights, are pruned before they are scored (two solid objects cannot be in the same place; one
may stand on another).

Shapes: N footprints of V = HULL_VERTICES vertices, (N, V, 2) float64 table-frame x-y (m).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull

from perch_jax.geometry.models import ObjectModel

HULL_VERTICES = 24
# How far (m) an object may sink into one it rests on: poses, meshes and measured tops are a few
# mm off (YCB-Video scene 2: the annotated potted meat can sinks 8 mm into the sugar box).
STACK_TOLERANCE = 0.015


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


def overlaps(polys: np.ndarray, other: np.ndarray, tol: float) -> np.ndarray:
    """(N,) whether each convex polygon in (N, V, 2) overlaps ``other`` (V2, 2) by more than tol."""

    def normals(p):
        e = np.roll(p, -1, axis=-2) - p
        return np.stack([-e[..., 1], e[..., 0]], -1)

    na = normals(polys)  # (N, V, 2)
    nb = normals(other)  # (V2, 2)
    la = np.linalg.norm(na, axis=-1, keepdims=True)
    lb = np.linalg.norm(nb, axis=-1, keepdims=True)
    na = na / np.maximum(la, 1e-12)
    nb = nb / np.maximum(lb, 1e-12)
    # axes of each polygon: project both polygons, look for a gap wider than -tol (overlap < tol)
    # (broadcast products, not einsum: these are tiny contractions that einsum runs slowly)
    pa = polys[..., 0][:, :, None] * na[..., 0][:, None, :] + polys[..., 1][:, :, None] * na[..., 1][:, None, :]  # (N, V, V axes)
    pb = other[:, 0][None, :, None] * na[..., 0][:, None, :] + other[:, 1][None, :, None] * na[..., 1][:, None, :]  # (N, V2, V axes)
    sep_a = (pa.max(1) < pb.min(1) + tol) | (pb.max(1) < pa.min(1) + tol)
    sep_a &= la[..., 0] > 1e-12
    qa = polys @ nb.T  # (N, V, V2 axes)
    qb = other @ nb.T  # (V2, V2 axes)
    sep_b = (qa.max(1) < qb.min(0) + tol) | (qb.max(0) < qa.min(1) + tol)
    sep_b &= (lb[:, 0] > 1e-12)[None, :]
    return ~(sep_a.any(1) | sep_b.any(1))


def colliding(hulls: np.ndarray, centres: np.ndarray, radii: np.ndarray, placed: list, tol: float, z=None) -> np.ndarray:
    """(N,) whether each footprint in (N, V, 2) collides with any placed object by more than tol.

    ``placed``: (polygon (V2, 2), z range (2,) or None) per placed object; ``z``: (N, 2) the
    candidates' table-frame height ranges, or None. Two objects collide where their footprints
    overlap and, when both height ranges are known, those overlap by more than max(tol,
    STACK_TOLERANCE) too (one may stand on the other). A bounding-disc test first: only the few footprints near a placed object get the
    exact test.
    """
    out = np.zeros(len(hulls), bool)
    for poly, pz in placed:
        pc = poly.mean(0)
        pr = float(np.linalg.norm(poly - pc, axis=1).max())
        near = np.flatnonzero(np.linalg.norm(centres - pc, axis=1) < radii + pr - tol)
        if z is not None and pz is not None and near.size:
            near = near[np.minimum(z[near, 1], pz[1]) - np.maximum(z[near, 0], pz[0]) > max(tol, STACK_TOLERANCE)]
        if near.size:
            out[near] |= overlaps(hulls[near], poly, tol)
    return out


def moved_hulls(hulls, X, Y, dx, dy, dth):
    """Footprints (..., V, 2) of hypotheses at (X, Y) turned by dth about their origin and moved
    by (dx, dy); X, Y, dx, dy, dth of shape (...) (scalars for one footprint (V, 2))."""
    X, Y, dx, dy, dth = (np.asarray(v, np.float64)[..., None] for v in (X, Y, dx, dy, dth))
    cs, sn = np.cos(dth), np.sin(dth)
    rx, ry = hulls[..., 0] - X, hulls[..., 1] - Y
    return np.stack([cs * rx - sn * ry + X + dx, sn * rx + cs * ry + Y + dy], -1)
