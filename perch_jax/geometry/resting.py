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
from scipy.spatial import ConvexHull, cKDTree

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


def tipping_angle(mesh: trimesh.Trimesh, T: np.ndarray, contact: float = 0.002) -> float:
    """How far (radians) a model resting with table-from-model ``T`` must tilt before it tips over:
    atan(distance from its centre of mass to the edge of its support polygon / the centre's
    height); 0 when the centre is outside the polygon. The support polygon is the convex hull of
    the vertices within ``contact`` of the table."""
    v = mesh.vertices @ T[:3, :3].T + T[:3, 3]
    com = (mesh.center_mass if mesh.is_watertight else mesh.vertices.mean(0)) @ T[:3, :3].T + T[:3, 3]
    foot = v[v[:, 2] <= v[:, 2].min() + contact][:, :2]
    if len(foot) < 3:
        return 0.0
    try:
        hull = foot[ConvexHull(foot).vertices]
    except Exception:  # degenerate (collinear) support: an edge, not a face
        return 0.0
    e0, e1 = hull, np.roll(hull, -1, axis=0)
    edge = e1 - e0
    # signed distance of the centre to each edge (counter-clockwise hull: inside is positive)
    cross = edge[:, 0] * (com[1] - e0[:, 1]) - edge[:, 1] * (com[0] - e0[:, 0])
    dist = cross / np.maximum(np.linalg.norm(edge, axis=1), 1e-12)
    margin = float(dist.min())
    return math.atan2(margin, max(float(com[2] - v[:, 2].min()), 1e-9)) if margin > 0 else 0.0


def stable_resting_poses(
    mesh: trimesh.Trimesh,
    floor: float = 0.05,
    merge_tol: float | None = None,
    max_poses: int = 8,
    seed: int = 0,
    steady_deg: float = 15.0,
) -> RestingPoses:
    """Stable resting poses, merged when equivalent up to yaw, above a probability floor.

    The probabilities are trimesh's quasi-static drop model, which underrates the poses people
    actually put objects in when the object is tall: YCB-Video's pitcher standing upright gets
    0.027, LM-O's driller 0.03 and glue 0.035. The steadiest pose (the largest
    ``tipping_angle``) and any that needs ``steady_deg`` to tip over (the pitcher upright: 19
    degrees, against 13 for its sides; the driller 16, the glue 15.5) are therefore kept whatever
    their probability, the likely ones first, at most ``max_poses`` in all.

    Args:
      mesh: the model (metres).
      floor: drop merged poses less likely than this (the most likely one, and the steady ones,
        are always kept).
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
    tip = [tipping_angle(mesh, settled[reps[k]]) for k in range(len(reps))]
    steady = [t >= math.radians(steady_deg) or t == max(tip) for t in tip]
    keep = [k for k in range(len(reps)) if w[k] >= floor or k == int(np.argmax(w)) or steady[k]]
    # the likely ones first, then the steady ones, at most max_poses
    keep = sorted(keep, key=lambda k: (not (w[k] >= floor or k == int(np.argmax(w))), -w[k]))[:max_poses]
    T = np.stack([settled[reps[k]] for k in keep])
    p = w[keep] / w[keep].sum()
    return RestingPoses(T, p, "stable")


def _same_up_to_yaw(a: np.ndarray, b: np.ndarray, tol: float, step_deg: float = 5.0, chunk: int = 12) -> bool:
    """Whether point clouds a and b (resting on z = 0) coincide after a yaw and an x-y shift.

    The yaws are tried ``chunk`` at a time in one KD-tree query on every core, each yaw's points
    and mean distance computed as one at a time would (the same poses on the 29 shared meshes;
    the pitcher base's 529 comparisons 16.5 -> 9.7 s on 2 cores, BENCHMARKS.md "Model
    preprocessing")."""
    # Cheap rejection: heights must agree.
    if abs(a[:, 2].max() - b[:, 2].max()) > 2 * tol:
        return False
    a = a - np.r_[a[:, :2].mean(0), 0.0]
    b = b - np.r_[b[:, :2].mean(0), 0.0]
    tree = cKDTree(b)
    angles = np.radians(np.arange(0.0, 360.0, step_deg))
    for s0 in range(0, len(angles), chunk):
        rotated = []
        for ang in angles[s0 : s0 + chunk]:
            c, s = math.cos(ang), math.sin(ang)
            rotated.append(a @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T)
        d, _ = tree.query(np.concatenate(rotated), distance_upper_bound=4 * tol, workers=-1)
        d = np.minimum(d, 4 * tol).reshape(len(rotated), len(a))
        if min(float(row.mean()) for row in d) <= tol:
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
