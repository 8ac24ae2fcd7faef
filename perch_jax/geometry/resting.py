"""Resting poses: the orientations in which an object lies still on a support plane.

PERCH searches over (model, resting pose, x, y, yaw). The resting poses come from
``trimesh.poses.compute_stable_poses`` (convex-hull facets under the centre of mass, with the
probability of landing on each), after merging poses that are the same configuration up to yaw (the
many facets of a lying can are one resting pose) and dropping those below a probability floor.
Users can also give resting orientations explicitly.

A resting transform ``T`` (4x4, table-from-model) puts the model on the plane z = 0 with its lowest
point at z = 0 and its origin above (x, y) = (0, 0); a hypothesis at (x, y, yaw) is then
``Trans(x, y, 0) @ Rz(yaw) @ T``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from perch_jax.errors import InputError


@dataclasses.dataclass(frozen=True)
class RestingPoses:
    """Resting orientations of a model.

    Attributes:
      transforms: (n, 4, 4) float64 table-from-model, each with the model's lowest point on z = 0
        and its origin at x = y = 0.
      probabilities: (n,) probability of each (sums to 1).
      source: "stable" (computed) or "given" (explicit).
    """

    transforms: np.ndarray
    probabilities: np.ndarray
    source: str = "stable"

    def __len__(self) -> int:
        return len(self.transforms)


def _settle(mesh: trimesh.Trimesh, R: np.ndarray) -> np.ndarray:
    """Table-from-model transform with rotation R, lowest point on z = 0, origin over (0, 0)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[2, 3] = -float((mesh.vertices @ R.T)[:, 2].min())
    return T


def given_resting_poses(mesh: trimesh.Trimesh, rotations, probabilities=None) -> RestingPoses:
    """Resting poses from explicit (n, 3, 3) table-from-model rotations (or 4x4 transforms)."""
    R = np.asarray(rotations, dtype=np.float64)
    if R.ndim == 2:
        R = R[None]
    if R.ndim != 3 or R.shape[1:] not in ((3, 3), (4, 4)):
        raise InputError("resting_poses", f"expected (n, 3, 3) rotations or (n, 4, 4) transforms, got shape {R.shape}")
    R = R[:, :3, :3]
    if len(R) == 0:
        raise InputError("resting_poses", "at least one resting orientation is needed")
    for i, r in enumerate(R):
        if not np.all(np.isfinite(r)) or np.abs(r @ r.T - np.eye(3)).max() > 1e-4 or np.linalg.det(r) < 0:
            raise InputError(f"resting_poses[{i}]", "is not a rotation matrix (orthonormal, determinant +1)")
    if probabilities is None:
        p = np.full(len(R), 1.0 / len(R))
    else:
        p = np.asarray(probabilities, dtype=np.float64).reshape(-1)
        if p.shape != (len(R),) or np.any(~np.isfinite(p)) or np.any(p < 0) or p.sum() <= 0:
            raise InputError("resting_probabilities", "needs one non-negative weight per resting pose")
        p = p / p.sum()
    return RestingPoses(np.stack([_settle(mesh, r) for r in R]), p, "given")


def stable_resting_poses(
    mesh: trimesh.Trimesh,
    floor: float = 0.05,
    merge_tol: float | None = None,
    max_poses: int = 8,
    seed: int = 0,
) -> RestingPoses:
    """Stable resting poses, merged when equivalent up to yaw, above a probability floor.

    Args:
      mesh: the model (metres).
      floor: drop merged poses less likely than this (the most likely one is always kept).
      merge_tol: two poses are one when their surfaces coincide within this mean distance (m) after
        the best yaw; default 2% of the model's diameter, at least 2 mm.
      max_poses: keep at most this many (most likely first).
    """
    transforms, probs = trimesh.poses.compute_stable_poses(mesh)
    order = np.argsort(-probs)
    transforms, probs = transforms[order], probs[order]
    diameter = float(np.linalg.norm(mesh.extents))
    tol = merge_tol if merge_tol is not None else max(0.002, 0.02 * diameter)
    rng = np.random.default_rng(seed)
    samples = mesh.sample(1500, seed=rng) if _sample_takes_seed() else _sample(mesh, 1500, rng)
    settled = [_settle(mesh, T[:3, :3]) for T in transforms]
    clouds = [s @ T[:3, :3].T + T[:3, 3] for s, T in ((samples, T) for T in settled)]
    reps: list[int] = []
    weight: list[float] = []
    for i, cloud in enumerate(clouds):
        for k, r in enumerate(reps):
            if _same_up_to_yaw(clouds[r], cloud, tol):
                weight[k] += probs[i]
                break
        else:
            reps.append(i)
            weight.append(float(probs[i]))
    w = np.asarray(weight)
    keep = [k for k in range(len(reps)) if w[k] >= floor or k == int(np.argmax(w))]
    keep = sorted(keep, key=lambda k: -w[k])[:max_poses]
    T = np.stack([settled[reps[k]] for k in keep])
    p = w[keep] / w[keep].sum()
    return RestingPoses(T, p, "stable")


def _same_up_to_yaw(a: np.ndarray, b: np.ndarray, tol: float, step_deg: float = 5.0) -> bool:
    """Whether point clouds a and b (resting on z = 0) coincide after a yaw and an x-y shift."""
    # Cheap rejection: heights must agree.
    if abs(a[:, 2].max() - b[:, 2].max()) > 2 * tol:
        return False
    a = a - np.r_[a[:, :2].mean(0), 0.0]
    b = b - np.r_[b[:, :2].mean(0), 0.0]
    tree = cKDTree(b)
    best = math.inf
    for ang in np.radians(np.arange(0.0, 360.0, step_deg)):
        c, s = math.cos(ang), math.sin(ang)
        ar = a @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
        d, _ = tree.query(ar, distance_upper_bound=4 * tol)
        d = np.minimum(d, 4 * tol)
        best = min(best, float(d.mean()))
        if best <= tol:
            return True
    return False


def _sample_takes_seed() -> bool:
    import inspect

    return "seed" in inspect.signature(trimesh.Trimesh.sample).parameters


def _sample(mesh, n, rng):
    pts, _ = trimesh.sample.sample_surface(mesh, n)
    return pts


def yaw_rotation(yaw: float) -> np.ndarray:
    """(4, 4) rotation by ``yaw`` radians about the table normal (+z)."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T
