"""Pose-error metrics and recall tables.

Per estimate (all symmetry-aware where the metric is):

- ``dt``, ``dyaw``: translation error in the table plane (m) and yaw error (rad) in the table frame,
  the yaw error taken modulo the object's yaw period in its resting pose (0 for a continuous
  symmetry about the vertical); PERCH's Fig. 3.5 counts a pose correct when dt < Dt and
  dyaw < Dtheta.
- ``add``: mean distance between model points under the two poses (Hinterstoisser et al.).
- ``adds`` (ADI): mean distance from each point under the true pose to the nearest point under the
  estimate; recall at ADD-S < 0.1 diameter is the headline figure.
- ``mssd``, ``mspd``: BOP's maximum symmetry-aware surface / projection distances, minimised over
  the declared symmetries (continuous ones sampled every 10 degrees).
- ``vsd``: BOP's visible surface discrepancy (step cost, bop19 visibility, delta = 15 mm,
  tau = 0.05 .. 0.5 of the diameter) from depth renders of both poses against the test depth.

Ground-truth instances are matched to estimates of the same object by minimum ADD-S (one to one);
an unmatched instance counts as a miss.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from perch_jax.geometry.symmetry import Symmetry

DT_GRID = (0.01, 0.02, 0.03, 0.04, 0.05, 0.10, 0.20)  # m
DYAW_GRID = (5, 10, 15, 20, 30, 45, 90, 180)  # degrees
VSD_TAUS = tuple(np.arange(0.05, 0.51, 0.05).round(2))
VSD_DELTA = 0.015
BOP_THRESHOLDS = tuple(np.arange(0.05, 0.51, 0.05).round(2))  # VSD / MSSD (x diameter)
MSPD_THRESHOLDS = tuple(range(5, 51, 5))  # px at 640 wide


def transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def add(points, T_est, T_gt) -> float:
    return float(np.linalg.norm(transform(points, T_est) - transform(points, T_gt), axis=1).mean())


def adds(points, T_est, T_gt) -> float:
    d, _ = cKDTree(transform(points, T_est)).query(transform(points, T_gt))
    return float(d.mean())


def symmetry_transforms(sym: Symmetry, step_deg: float = 10.0) -> list[np.ndarray]:
    n = max(1, int(round(360 / step_deg)))
    out = []
    for R in sym.rotations(n_continuous=n):
        T = np.eye(4)
        T[:3, :3] = R
        out.append(T)
    return out


def mssd(points, T_est, T_gt, sym: Symmetry) -> float:
    pe = transform(points, T_est)
    return min(float(np.linalg.norm(pe - transform(points, T_gt @ S), axis=1).max()) for S in symmetry_transforms(sym))


def mspd(points, T_est, T_gt, sym: Symmetry, K: np.ndarray) -> float:
    def proj(p):
        q = p @ K.T
        return q[:, :2] / q[:, 2:3]

    pe = proj(transform(points, T_est))
    return min(float(np.linalg.norm(pe - proj(transform(points, T_gt @ S)), axis=1).max()) for S in symmetry_transforms(sym))


def table_errors(T_est, T_gt, camera_from_table, sym: Symmetry) -> tuple[float, float]:
    """(dt, dyaw) in the table frame: x-y distance of the origins and symmetry-aware yaw error."""
    inv = np.linalg.inv(camera_from_table)
    A, B = inv @ T_est, inv @ T_gt
    dt = float(np.linalg.norm(A[:2, 3] - B[:2, 3]))
    # Yaw: rotation of B onto A about the vertical, for the best symmetric equivalent.
    best = math.pi
    for S in symmetry_transforms(sym, 5.0):
        M = A[:3, :3] @ (B[:3, :3] @ S[:3, :3]).T
        yaw = abs(math.atan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1]))
        best = min(best, yaw)
    return dt, best


def vsd(depth_test, depth_est, depth_gt, K, diameter, delta=VSD_DELTA, taus=VSD_TAUS) -> list[float]:
    """BOP VSD errors (one per tau) from three depth images in metres (0 = none)."""
    from perch_jax.geometry.camera import Camera

    H, W = depth_test.shape
    cam = Camera.from_K(K, W, H)
    norm = np.linalg.norm(cam.rays(), axis=2)
    dist_test, dist_est, dist_gt = (np.asarray(d) * norm for d in (depth_test, depth_est, depth_gt))
    visib_gt = ((dist_gt - dist_test <= delta) | (dist_test == 0)) & (dist_gt > 0)
    visib_est = ((dist_est - dist_test <= delta) | (dist_test == 0)) & (dist_est > 0)
    visib_est |= visib_gt & (dist_est > 0)
    inter = visib_gt & visib_est
    union = visib_gt | visib_est
    n_union = int(union.sum())
    if n_union == 0:
        return [1.0] * len(taus)
    d = np.abs(dist_gt[inter] - dist_est[inter]) / diameter
    comp = n_union - int(inter.sum())
    return [float(((d >= t).sum() + comp) / n_union) for t in taus]


@dataclasses.dataclass
class Match:
    """One ground-truth instance and its matched estimate (errors are NaN when unmatched)."""

    scene_id: int
    im_id: int
    obj_id: int
    visib_fract: float | None
    matched: bool
    errors: dict


def match_image(gts, ests, points: dict[int, np.ndarray]) -> list[tuple[int, int | None]]:
    """(gt index, estimate index or None) pairs, one to one per object id, by minimum ADD-S."""
    out = []
    for oid in sorted({g.obj_id for g in gts}):
        gi = [i for i, g in enumerate(gts) if g.obj_id == oid]
        ei = [j for j, e in enumerate(ests) if e.obj_id == oid]
        if not ei:
            out += [(i, None) for i in gi]
            continue
        C = np.array([[adds(points[oid], ests[j].pose, gts[i].pose) for j in ei] for i in gi])
        rows, cols = linear_sum_assignment(C)
        m = dict(zip(rows, cols))
        out += [(gi[r], ei[m[r]] if r in m else None) for r in range(len(gi))]
    return out


def recall_tables(matches: list[Match], diameters: dict[int, float], width: int = 640) -> dict:
    """Recall figures over all ground-truth instances (see the module docstring)."""
    n = len(matches)
    if n == 0:
        return {"n_gt": 0}

    def col(k):
        return np.array([m.errors.get(k, np.nan) if m.matched else np.nan for m in matches], float)

    diam = np.array([diameters[m.obj_id] for m in matches])
    adds_e, add_e, dt, dyaw = col("adds"), col("add"), col("dt"), col("dyaw")
    ok = lambda mask: float(np.nan_to_num(mask, nan=0).astype(bool).mean())  # noqa: E731
    grid = {f"{t * 100:g}cm": {f"{a}deg": ok((dt < t) & (dyaw < math.radians(a))) for a in DYAW_GRID} for t in DT_GRID}
    out = {
        "n_gt": n,
        "n_matched": int(sum(m.matched for m in matches)),
        "adds_recall": ok(adds_e < 0.1 * diam),
        "add_recall": ok(add_e < 0.1 * diam),
        "grid": grid,
    }
    if not np.all(np.isnan(col("mssd"))):
        mssd_r = [ok(col("mssd") < th * diam) for th in BOP_THRESHOLDS]
        mspd_r = [ok(col("mspd") < th * width / 640) for th in MSPD_THRESHOLDS]
        out["ar_mssd"] = float(np.mean(mssd_r))
        out["ar_mspd"] = float(np.mean(mspd_r))
        if "vsd" in next((m.errors for m in matches if m.matched), {}):
            V = np.array([m.errors["vsd"] if m.matched else [1.0] * len(VSD_TAUS) for m in matches])
            out["ar_vsd"] = float(np.mean([(V < th).mean() for th in BOP_THRESHOLDS]))
            out["ar"] = float(np.mean([out["ar_vsd"], out["ar_mssd"], out["ar_mspd"]]))
    vf = np.array([m.visib_fract if m.visib_fract is not None else np.nan for m in matches], float)
    if np.any(np.isfinite(vf)):
        low = vf < 0.5
        out["adds_recall_visib_lt_0.5"] = ok((adds_e < 0.1 * diam)[low]) if low.any() else None
        out["n_visib_lt_0.5"] = int(low.sum())
    return out
