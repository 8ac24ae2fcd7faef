"""Silhouette edge support of every PPF pose on the real frames (the data that chose
``geometric_edge_support``; BENCHMARKS.md, "Silhouette edge support for PPF's poses").

    python benchmarks/edge_support.py [--real ../shared/real] [--json out.json]

Per real frame (LM-O 2/3, YCB-V 1/0 and 2/0, skipped when absent): the set-up RANSAC-Tree runs
with ``geometric_poses`` (table found, PPF matches and voted poses per model), then per
ground-truth model all its distinct PPF poses (``geometric_source.ppf_pose_batch``, at most 400)
rendered and scored alone at the search's width (the tree's fitness), each with its
``silhouette.support_share`` and ADD-S / d to the nearest instance of the model. Printed as a
Markdown table: the poses within 0.1 d, their median support, the median support of the 10
cheapest wrong ones, and how many right poses the kept batch (the ``ransac_batch`` cheapest of
those at or above a threshold) holds with no filter, at 0.4 and at 0.5. No timing is measured.
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset
from perch_jax.data.evaluate import model_points
from perch_jax.estimation import problem
from perch_jax.estimation import ransac_tree as RT
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.geometric_source import GeometricMatches, ppf_pose_batch
from perch_jax.estimation.silhouette import support_shares

FRAMES = (("lmo", 2, 3), ("ycbv", 1, 0), ("ycbv", 2, 0))
THRESHOLDS = (0.0, 0.4, 0.5)


def frame_rows(ds: BopDataset, name: str, scene: int, im: int, cfg: EstimatorConfig) -> list[dict]:
    gts = ds.ground_truth(scene, im)
    models = {g.obj_id: ds.load_model(g.obj_id) for g in gts}
    fr = problem.prepare(ds.observation(scene, im), [models[g.obj_id] for g in gts], cfg)
    tree, _ = RT.frame_tree(fr, cfg)
    geo = GeometricMatches(fr, cfg)
    rows = []
    for obj_id in dict.fromkeys(g.obj_id for g in gts):
        m = models[obj_id]
        cs = tree.add(m.name, ppf_pose_batch(m, geo.matches(m.name)[1]), "ppf")
        if cs is None:
            continue
        pts = model_points(m)
        adds = [min(M.adds(pts, p, g.pose) / m.diameter for g in gts if g.obj_id == obj_id) for p in cs.poses]
        rows.append(
            {
                "frame": f"{name} {scene}/{im}",
                "obj": obj_id,
                "cost": cs.fitness.tolist(),
                "adds": adds,
                "support": support_shares(fr.scorer, cs.cid).tolist(),
            }
        )
    return rows


def kept_right(cost, right, support, t: float, keep: int) -> int:
    ok = support >= t
    order = np.argsort(np.where(ok, cost, np.inf), kind="stable")[:keep]
    return int(right[order[ok[order]]].sum())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--real", default=str(pathlib.Path(__file__).resolve().parents[2] / "shared/real"))
    ap.add_argument("--json", help="write every pose's cost, ADD-S / d and support here")
    a = ap.parse_args(argv)
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, geometric_poses=True)
    rows = []
    for name, scene, im in FRAMES:
        if not (pathlib.Path(a.real) / name).is_dir():
            print(f"{name}: absent, skipped")
            continue
        rows += frame_rows(BopDataset(pathlib.Path(a.real) / name), name, scene, im, cfg)
    print(
        "| frame | obj | PPF poses | within 0.1 d | their support (median) | the 10 cheapest wrong: support (median) | right among the kept: "
        + " / ".join(str(t) for t in THRESHOLDS)
        + " |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        c, e, s = (np.array(r[k]) for k in ("cost", "adds", "support"))
        right = e < 0.1
        wrong = np.argsort(np.where(right, np.inf, c), kind="stable")[:10]
        med = f"{np.median(s[right]):.2f}" if right.any() else "-"
        kept = " / ".join(str(kept_right(c, right, s, t, cfg.ransac_batch)) for t in THRESHOLDS)
        print(f"| {r['frame']} | {r['obj']} | {len(c)} | {int(right.sum())} | {med} | {np.median(s[wrong]):.2f} | {kept} |")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(rows))


if __name__ == "__main__":
    main()
