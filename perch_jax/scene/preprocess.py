"""Preprocessing (thesis Sec. 3.6.2): keep what stands on the table.

:func:`preprocess` removes the plane, points below it, points above ``max_height``, points
outside the table's footprint (walls beside the table stand outside it) and outside an optional
mask or workspace box, and flying pixels (:func:`flying_pixels`), and returns the object points
with the x-y search region they span.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage
from scipy.spatial import Delaunay

from perch_jax.errors import InputError
from perch_jax.scene.observation import Observation
from perch_jax.scene.support import Table, depth_sigma, estimate_table, wall_mask


def _near_polygon(pts: np.ndarray, poly: np.ndarray, margin: float) -> np.ndarray:
    """(N,) points inside the convex polygon or within ``margin`` of its boundary."""
    inside = Delaunay(poly).find_simplex(pts) >= 0
    a, b = poly, np.roll(poly, -1, 0)
    d = b - a
    t = np.clip(((pts[:, None, :] - a) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0, 1)
    dist = np.linalg.norm(pts[:, None, :] - (a + t[..., None] * d), axis=-1).min(1)
    return inside | (dist <= margin)


def flying_pixels(depth: np.ndarray, fx: float, min_support: int = 2) -> np.ndarray:
    """(H, W) bool valid pixels of (H, W) depth (m, 0 = missing) that lie on no surface: the
    flying pixels of depth edges, whose depth falls between the surfaces on either side.

    Each of a pixel's 8 neighbours that is valid and within tau(z) = max(4 sigma(z), 4 z / fx) of
    its depth supports it (a surface seen up to 75 degrees from head-on changes by 3.7 z / fx per
    pixel; sigma: the axial noise); a pixel with fewer than ``min_support`` is flying. A thin
    structure one pixel wide keeps the two neighbours along it. (scikit-image's rank filters take
    integer images and its edge-aware filters smooth depth rather than remove points, so this is
    eight array shifts.)
    """
    d = np.asarray(depth, np.float64)
    tau = np.maximum(4 * depth_sigma(d), 4 * d / fx)
    pad = np.pad(d, 1)
    H, W = d.shape
    support = np.zeros(d.shape, np.int8)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            if dy or dx:
                nb = pad[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W]
                support += (nb > 0) & (np.abs(nb - d) < tau)
    return (d > 0) & (support < min_support)


@dataclasses.dataclass(frozen=True)
class Preprocessed:
    """The observation reduced to the objects on the table.

    Attributes:
      observation: depth with every non-object pixel missing.
      table: the support plane.
      objects: (H, W) bool pixels kept.
      region: (x_min, x_max, y_min, y_max) table-frame search region of the object points (m).
      heights: (H, W) float32 height above the table (0 where not kept).
    """

    observation: Observation
    table: Table
    objects: np.ndarray
    region: tuple[float, float, float, float]
    heights: np.ndarray


def preprocess(
    obs: Observation,
    table: Table | None = None,
    *,
    mask=None,
    bounds=None,
    min_height: float | None = None,
    max_height: float = 0.5,
    margin: float = 0.02,
    footprint_margin: float | None = None,
    min_wall_extent: float = 0.4,
    min_points: int = 20,
    drop_flying: bool = True,
) -> Preprocessed:
    """Remove the table and everything that is not on it (see the module docstring).

    Args:
      obs: the observation; table: its support plane (estimated when None).
      mask: optional (H, W) bool image workspace; bounds: optional table-frame box
        (x_min, x_max, y_min, y_max).
      min_height: keep points at least this high (default: 3 sigma of the depth noise, >= 4 mm).
      max_height: drop points higher than this above the table (m).
      margin: grow the search region by this much around the object points (m).
      footprint_margin: if given, drop points more than this far (m) outside the visible table's
        footprint. Off by default: objects near the camera hide the table under them, and walls
        beside the table are removed as walls.
      min_wall_extent: vertical planes wider than this (and 30 cm tall) are walls, not objects.
      drop_flying: remove :func:`flying_pixels` from the object points.
    """
    table = table or estimate_table(obs)
    cam = obs.camera
    P = cam.backproject(obs.depth)
    valid = obs.valid.copy()
    if mask is not None:
        m = np.asarray(mask, bool)
        if m.shape != valid.shape:
            raise InputError("mask", f"mask is {m.shape[1]}x{m.shape[0]} but the depth is {valid.shape[1]}x{valid.shape[0]}")
        valid &= m
    h = table.height(P)
    lo = np.maximum(3 * depth_sigma(P[..., 2]), 0.004) if min_height is None else min_height
    above = valid & (h > lo) & ~table.inliers
    # Walls first, on everything above the table: the height cap would cut them into small pieces.
    keep = above & ~wall_mask(P, above, table.normal, min_wall_extent) & (h < max_height)
    Q = table.to_table(P)
    if footprint_margin is not None and len(table.footprint) >= 3:
        keep &= _near_polygon(Q[..., :2].reshape(-1, 2), table.footprint, footprint_margin).reshape(keep.shape)
    if bounds is not None:
        b = np.asarray(bounds, float)
        if b.shape != (4,) or not (b[0] < b[1] and b[2] < b[3]):
            raise InputError("bounds", "expected (x_min, x_max, y_min, y_max) with min < max")
        keep &= (Q[..., 0] >= b[0]) & (Q[..., 0] <= b[1]) & (Q[..., 1] >= b[2]) & (Q[..., 1] <= b[3])
    # Flying pixels at depth edges, then what is left isolated, are noise, not objects.
    if drop_flying:
        keep &= ~flying_pixels(obs.depth, cam.fx)
    keep = ndimage.binary_opening(keep, structure=np.ones((2, 2)))
    if keep.sum() < min_points:
        raise InputError("depth", f"only {int(keep.sum())} points stand on the table; nothing to estimate")
    xy = Q[keep][:, :2]
    region = (
        float(xy[:, 0].min() - margin),
        float(xy[:, 0].max() + margin),
        float(xy[:, 1].min() - margin),
        float(xy[:, 1].max() + margin),
    )
    depth = np.where(keep, obs.depth, 0).astype(np.float32)
    out = Observation(depth, cam, None)
    return Preprocessed(out, table, keep, region, np.where(keep, h, 0).astype(np.float32))
