"""Scoring estimates against BOP ground truth: every metric of :mod:`~perch_jax.data.metrics` over a dataset."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset, read_results
from perch_jax.errors import InputError

MAX_POINTS = 2000  # model points per object for ADD / ADD-S / MSSD / MSPD (vertices, subsampled)


def model_points(model, n=MAX_POINTS) -> np.ndarray:
    v = np.asarray(model.mesh.vertices)
    if len(v) > n:
        v = v[np.random.default_rng(0).choice(len(v), n, replace=False)]
    return v


def nearest_point_errors(points: np.ndarray, poses: np.ndarray, T_gt: np.ndarray) -> np.ndarray:
    """(N,) per pose of (N, 4, 4): the mean distance from each of ``points`` (P, 3) it places to
    the nearest point the true pose ``T_gt`` places (ADD-S's distance, from the estimate's side)."""
    est = np.einsum("nij,sj->nsi", poses[:, :3, :3], points) + poses[:, None, :3, 3]
    d, _ = cKDTree(points @ T_gt[:3, :3].T + T_gt[:3, 3]).query(est.reshape(-1, 3))
    return d.reshape(len(est), -1).mean(1)


VISIB_GT_MIN = 0.1  # BOP's rule: ground-truth objects less visible than this are not targets


def evaluate(
    bop_dir, results_csv, *, vsd: bool = True, split: str = "test", visib_gt_min: float = VISIB_GT_MIN, progress=None
) -> tuple[dict, list]:
    """Match estimates to ground truth and compute every metric. Returns (summary, matches).

    As in the BOP evaluation, only ground-truth objects at least ``visib_gt_min`` visible (where
    scene_gt_info.json gives the visible fraction) are targets; estimates matched to the others
    are neither hits nor misses.
    """
    from perch_jax.geometry.render import render_full

    say = progress or (lambda s: None)
    ds = BopDataset(bop_dir, split)
    ests = read_results(results_csv)
    by_image: dict[tuple[int, int], list] = {}
    for e in ests:
        by_image.setdefault((e.scene_id, e.im_id), []).append(e)
    known = set(ds.models_info())
    unknown = sorted({e.obj_id for e in ests} - known)
    if unknown:
        raise InputError("results", f"estimates for object ids not in the dataset: {unknown}")
    models, points, syms, diam = {}, {}, {}, {}

    def model(oid):
        if oid not in models:
            models[oid] = ds.load_model(oid)
            points[oid] = model_points(models[oid])
            syms[oid] = models[oid].symmetry
            diam[oid] = models[oid].diameter
        return models[oid]

    matches, times = [], {}
    images = [(s, i) for s in ds.scene_ids() for i in ds.image_ids(s)]
    for n, (s, i) in enumerate(images):
        gts = ds.ground_truth(s, i)
        es = by_image.get((s, i), [])
        if es:
            times[(s, i)] = max(e.time for e in es)
        for g in gts:
            model(g.obj_id)
        T_ct = ds.table(s, i)
        cam, _ = ds.camera(s, i)
        depth = ds.depth(s, i) if vsd else None
        for gi, ej in M.match_image(gts, es, points):
            g = gts[gi]
            if g.visib_fract is not None and g.visib_fract < visib_gt_min:
                continue
            if ej is None:
                matches.append(M.Match(s, i, g.obj_id, g.visib_fract, False, {}))
                continue
            e = es[ej]
            pts, sym = points[g.obj_id], syms[g.obj_id]
            err = {
                "add": M.add(pts, e.pose, g.pose),
                "adds": M.adds(pts, e.pose, g.pose),
                "mssd": M.mssd(pts, e.pose, g.pose, sym),
                "mspd": M.mspd(pts, e.pose, g.pose, sym, cam.K),
                "te": float(np.linalg.norm(e.pose[:3, 3] - g.pose[:3, 3])),
            }
            if T_ct is not None:
                err["dt"], err["dyaw"] = M.table_errors(e.pose, g.pose, T_ct, sym)
            if vsd:
                ml = models[g.obj_id].render.meshlets
                d = render_full(ml, np.stack([e.pose, g.pose]), cam)
                err["vsd"] = M.vsd(depth, d[0], d[1], cam.K, diam[g.obj_id])
            matches.append(M.Match(s, i, g.obj_id, g.visib_fract, True, err))
        say(f"image {n + 1}/{len(images)} (scene {s}, im {i}): {len(gts)} objects, {len(es)} estimates")
    summary = M.recall_tables(matches, diam, width=cam.width if images else 640)
    summary["n_est"] = len(ests)
    summary["n_images"] = len(images)
    summary["visib_gt_min"] = visib_gt_min
    if times:
        t = np.array([v for v in times.values() if v >= 0])
        if t.size:
            summary["time_per_image_s"] = {"mean": float(t.mean()), "median": float(np.median(t)), "max": float(t.max())}
    return summary, matches


def format_tables(summary: dict) -> str:
    lines = [
        f"ground-truth instances: {summary['n_gt']}   estimates: {summary.get('n_est', 0)}   matched: {summary.get('n_matched', 0)}",
        f"ADD-S < 0.1 d recall: {summary.get('adds_recall', float('nan')):.3f}   ADD < 0.1 d: {summary.get('add_recall', float('nan')):.3f}",
    ]
    if summary.get("n_visib_lt_0.5"):
        lines.append(
            f"ADD-S recall on the {summary['n_visib_lt_0.5']} objects less than half visible: {summary['adds_recall_visib_lt_0.5']:.3f}"
        )
    if "ar" in summary:
        lines.append(
            f"BOP AR {summary['ar']:.3f}  (VSD {summary['ar_vsd']:.3f}, MSSD {summary['ar_mssd']:.3f}, MSPD {summary['ar_mspd']:.3f})"
        )
    elif "ar_mssd" in summary:
        lines.append(f"BOP AR_MSSD {summary['ar_mssd']:.3f}, AR_MSPD {summary['ar_mspd']:.3f}")
    if "time_per_image_s" in summary:
        t = summary["time_per_image_s"]
        lines.append(f"time per image: median {t['median']:.2f} s, mean {t['mean']:.2f} s, max {t['max']:.2f} s")
    g = summary.get("grid")
    if g:
        cols = list(next(iter(g.values())))
        lines.append("")
        lines.append("recall: translation error < dt (rows) and yaw error < dtheta (columns), table frame (Fig. 3.5)")
        lines.append("dt      " + " ".join(f"{c:>7s}" for c in cols))
        for r, row in g.items():
            lines.append(f"{r:7s} " + " ".join(f"{row[c]:7.3f}" for c in cols))
    return "\n".join(lines)
