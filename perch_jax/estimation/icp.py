"""Local 3-DoF ICP on the support plane (thesis Sec. 3.6.2: refine a newly placed object).

The search places objects on a coarse grid of (x, y, yaw); every placement the search is about to
expand is refined by ICP of its *visible* rendered points (those not hidden by objects already in
the scene) against the observed points, matching only within ``max_dist`` (half the grid step) so
that the refinement stays local to its grid cell. Motion is restricted to the plane: a translation
(dx, dy) and a turn about the vertical through the object's origin, solved in closed form (2-D
Procrustes) at every iteration.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree


class ObservedCloud:
    """The observed object points in the table frame, with a KD-tree over them (built once)."""

    def __init__(self, points_table: np.ndarray):
        self.points = np.asarray(points_table, np.float64).reshape(-1, 3)
        self.tree = cKDTree(self.points)


def icp_3dof(
    source: np.ndarray,
    cloud: ObservedCloud,
    origin_xy: np.ndarray,
    max_dist: float,
    iterations: int = 20,
    tol: float = 1e-5,
    min_matches: int = 10,
):
    """Refine a placement by planar ICP.

    Args:
      source: (n, 3) visible rendered points of the object, table frame.
      cloud: the observed points; origin_xy: (2,) the object's origin on the table (turn centre).
      max_dist: correspondences farther than this are ignored (m).
    Returns:
      (dx, dy, dyaw, rms, matches): the planar motion (apply as: rotate about origin_xy by dyaw,
      then translate by (dx, dy)), the RMS distance of the final matches, and their number.
      A zero motion when there are too few matches.
    """
    src = np.asarray(source, np.float64)
    if len(src) < min_matches:
        return 0.0, 0.0, 0.0, math.inf, 0
    c = np.asarray(origin_xy, np.float64)
    th, t = 0.0, np.zeros(2)
    rms, m = math.inf, 0
    for _ in range(iterations):
        cs, sn = math.cos(th), math.sin(th)
        R = np.array([[cs, -sn], [sn, cs]])
        cur = src.copy()
        cur[:, :2] = (src[:, :2] - c) @ R.T + c + t
        d, j = cloud.tree.query(cur, distance_upper_bound=max_dist)
        ok = np.isfinite(d)
        m = int(ok.sum())
        if m < min_matches:
            return 0.0, 0.0, 0.0, math.inf, m
        rms = float(np.sqrt(np.mean(d[ok] ** 2)))
        a = cur[ok, :2]
        b = cloud.points[j[ok], :2]
        # Closed-form 2-D rigid alignment of a onto b, then compose with the current motion.
        ma, mb = a.mean(0), b.mean(0)
        A, Bm = a - ma, b - mb
        ang = math.atan2(float((A[:, 0] * Bm[:, 1] - A[:, 1] * Bm[:, 0]).sum()), float((A * Bm).sum()))
        ca, sa = math.cos(ang), math.sin(ang)
        Ri = np.array([[ca, -sa], [sa, ca]])
        # x -> Ri (x - ma) + mb, applied after the current motion x -> R (x0 - c) + c + t.
        th += ang
        t = Ri @ (c + t - ma) + mb - c
        if abs(ang) < tol and np.linalg.norm(Ri @ (c - ma) + mb - c) < tol:
            break
    # keep the motion local: at most max_dist of translation
    n = float(np.linalg.norm(t))
    if n > max_dist:
        t *= max_dist / n
    return float(t[0]), float(t[1]), float(th), rms, m


def apply_6dof(table_from_model: np.ndarray, motion: np.ndarray, matches: np.ndarray, min_matches: int = 10) -> np.ndarray:
    """(N, 4, 4) table-frame poses moved by the scorer's local 6-DoF ICP (Scorer.refine_local_poses):
    ``motion`` (N, 6) (rx, ry, rz, tx, ty, tz), a turn about each model origin then a shift; a pose
    with under ``min_matches`` correspondences (``matches`` (N,)) stays where it was."""
    from scipy.spatial.transform import Rotation

    m = np.where((np.asarray(matches) >= min_matches)[:, None], motion, 0.0).astype(np.float64)
    T = np.asarray(table_from_model, np.float64)
    out = T.copy()
    out[:, :3, :3] = Rotation.from_rotvec(m[:, :3]).as_matrix() @ T[:, :3, :3]
    out[:, :3, 3] = T[:, :3, 3] + m[:, 3:]
    return out


def apply_3dof(table_from_model: np.ndarray, dx: float, dy: float, dyaw: float) -> np.ndarray:
    """Turn a table-frame pose by dyaw about the vertical through its origin, then shift it."""
    T = np.asarray(table_from_model, np.float64).copy()
    cs, sn = math.cos(dyaw), math.sin(dyaw)
    Rz = np.array([[cs, -sn, 0], [sn, cs, 0], [0, 0, 1.0]])
    T[:3, :3] = Rz @ T[:3, :3]
    T[0, 3] += dx
    T[1, 3] += dy
    return T
