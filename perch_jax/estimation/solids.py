"""Collisions in 3-D: how deep one object's solid reaches into another's.

Two placements collide where a point of one solid lies more than a tolerance inside the other,
the depth read from the other model's signed-distance volume (``geometry.volume``, negative
inside). Each model's solid is a fixed set of its interior voxel centres and its inside-depth
grid (``Solid``): each point's depth is read to within a voxel (nearest voxel centre), and an
overlap is found only where a sample point falls in it, so one thinner than about the sample
spacing (about 1 cm in a 20 cm object) may go unseen.

Unlike 2-D footprints (convex hulls on the table, ``footprints``), this lets non-convex objects
nest and touch as real ones do (LM-O's annotated watering can with its driller and its duck:
their convex footprints overlap, their solids do not touch) and objects rest on one another,
and still refuses two solids in one place. The depth is clamped where the volume grid's
distances end (about 2.5 cm inside: ``geometry.volume.MAX_DELTA`` and two voxels), so
tolerances must stay below that.

Shapes: N candidate poses (N, 4, 4) float64 (any common frame, table or camera); P interior
points (P, 3) float32 in the model frame.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from perch_jax.geometry.volume import VolumeGrid

SAMPLES = 1024  # interior points per model
BOX_SLACK = 1e-3  # grid units: far above float32 rounding of the placed points' coordinates (< 1e-4)


@dataclasses.dataclass(frozen=True)
class Solid:
    """A model's solid for collision tests.

    Attributes:
      depth: (nx * ny * nz,) float32, how deep each voxel centre lies inside the surface (m; 0
        outside), flattened in grid order: the volume grid with one voxel of 0 added on every
        side, so that a point outside the grid reads 0 from the border voxel it is clipped to.
      shape: (nx, ny, nz); origin: (3,) centre of voxel (0, 0, 0); spacing: voxel size (m).
      points: (P, 3) float32 interior points (``interior_points``); radius: the largest
        distance from the model origin to its surface (m), for the bounding-sphere test.
    """

    depth: np.ndarray
    shape: tuple
    origin: np.ndarray
    spacing: float
    points: np.ndarray
    radius: float

    @classmethod
    def of(cls, volume: VolumeGrid, radius: float, n: int = SAMPLES) -> Solid:
        depth = np.pad(np.maximum(-volume.sdf, 0.0).astype(np.float32), 1)
        pts = interior_points(volume, n).astype(np.float32)
        origin = np.asarray(volume.origin, np.float64) - volume.spacing
        return cls(depth.ravel(), depth.shape, origin, float(volume.spacing), pts, float(radius))

    @functools.cached_property
    def inside_box(self) -> tuple[np.ndarray, np.ndarray]:
        """((3,), (3,)) the grid coordinates (+ 0.5, as :meth:`depth_of` reads them) that bound
        every voxel with a depth above 0: [lowest index, highest index + 1) per axis, widened by
        BOX_SLACK for float32 rounding; an empty box (+inf, -inf) if none."""
        idx = np.argwhere(self.depth.reshape(self.shape) > 0)
        if len(idx) == 0:
            return np.full(3, np.inf), np.full(3, -np.inf)
        return idx.min(0) - BOX_SLACK, idx.max(0) + 1.0 + BOX_SLACK

    def depth_of(self, T_from: np.ndarray, points: np.ndarray, T_self: np.ndarray) -> np.ndarray:
        """(N,) the deepest any of ``points`` (P, 3), placed by each of ``T_from`` (N, 4, 4), lies
        inside this solid placed by ``T_self`` (4, 4) or (N, 4, 4); metres, 0 if none is inside
        (nearest voxel).

        Only poses whose points' bounding box, placed, meets :attr:`inside_box` read the grid:
        every other pose's points all fall in voxels of depth 0, so it is 0 exactly."""
        M = np.linalg.inv(T_self) @ T_from  # (N, 4, 4): points' frame -> this model's frame
        s = 1.0 / self.spacing
        A = (M[..., :3, :3] * s).astype(np.float32)
        b = ((M[..., :3, 3] - self.origin) * s + 0.5).astype(np.float32)
        out = np.zeros(len(M), np.float32)
        if len(points) == 0 or len(M) == 0:
            return out
        lo, hi = points.min(0), points.max(0)
        corners = np.stack(np.meshgrid(*zip(lo, hi), indexing="ij"), -1).reshape(8, 3)
        c = corners[None] @ np.swapaxes(A, -1, -2) + b[:, None]  # (N, 8, 3)
        box_lo, box_hi = self.inside_box
        meets = np.flatnonzero(((c.max(1) >= box_lo) & (c.min(1) < box_hi)).all(1))
        if meets.size == 0:
            return out
        A, b = A[meets], b[meets]
        flat = None  # (P, n) flat voxel index of every point at every pose, one axis at a time
        for j, n_j in enumerate(self.shape):
            g = points @ A[:, j, :].T  # (P, n) grid coordinate + 0.5 (one BLAS product)
            g += b[:, j]
            np.clip(g, 0, n_j - 1, out=g)  # outside the grid: a border voxel (depth 0)
            i = g.astype(np.int32)  # floor
            flat = i if flat is None else flat * n_j + i
        out[meets] = self.depth[flat].max(0)
        return out


def interior_points(volume: VolumeGrid, n: int = SAMPLES) -> np.ndarray:
    """(<= n, 3) model-frame centres of voxels inside the surface (sdf <= 0), evenly strided
    through the grid's order (deterministic). A shell thinner than a voxel (YCB's bowl) has no
    inside voxel: its surface voxels (sdf <= one voxel) are its points, and nothing reaches into
    it deeper than the tolerance, so it is tested by the other object's solid only."""
    idx = np.argwhere(volume.sdf <= 0)
    if len(idx) == 0:
        idx = np.argwhere(volume.sdf <= volume.spacing)
    if len(idx) > n:
        idx = idx[np.linspace(0, len(idx) - 1, n).round().astype(int)]
    return volume.origin + volume.spacing * idx.astype(np.float64)


def colliding(solid: Solid, T: np.ndarray, placed: list, tol: float) -> np.ndarray:
    """(N,) whether each pose ``T`` (N, 4, 4) of ``solid`` reaches more than ``tol`` into any
    ``placed`` object, or one of them into it; ``placed``: (Solid, T (4, 4)) per object. A
    bounding-sphere test first: only poses near a placed object get the exact test, the second
    direction only for those the first did not already find colliding."""
    out = np.zeros(len(T), bool)
    for other, T2 in placed:
        near = np.flatnonzero(~out & (np.linalg.norm(T[:, :3, 3] - T2[:3, 3], axis=1) < solid.radius + other.radius - tol))
        if near.size:
            hit = other.depth_of(T[near], solid.points, T2) > tol
            out[near[hit]] = True
            rest = near[~hit]
            if rest.size:
                out[rest] = solid.depth_of(np.broadcast_to(T2, (rest.size, 4, 4)), other.points, T[rest]) > tol
    return out
