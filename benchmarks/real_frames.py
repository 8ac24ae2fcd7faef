"""Real frames (``../shared/real``): estimate every frame, then say per object what went wrong.

    python benchmarks/real_frames.py [--real ../shared/real] [--time-limit 60] [--json out.json]
        [--config JSON] [--warmup DIR] [--datasets lmo,ycbv]

Per ground-truth object: its visible fraction (BOP 2019 rule: the object rendered alone, its
pixels where the measured depth is missing or no more than 15 mm in front of it), found or not,
ADD-S / diameter, and the diagnosis of a failure, in the order a frame travels:

- ``points``: the share of the object's visible pixels that survived preprocessing (table and
  walls removed, the rest kept as object points) -- low means the table/preprocessing lost it;
- ``best hypothesis``: the smallest ADD-S / diameter over the object's hypotheses after set-up
  (grid, resting poses, ICP, support pruning) -- over 0.1 means the right pose never reached the
  search;
- ``cost true / best hypothesis / answer``: C-PERCH edge cost of the true pose, of the nearest
  hypothesis and of the returned pose, each scored
  alone against the frame (no parent), with its terms -- a true pose dearer than the answer means
  the cost prefers the wrong pose;
- the search's status and time.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset
from perch_jax.data.evaluate import model_points, nearest_point_errors
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.dataset import estimate_image, warm_up
from perch_jax.estimation.problem import set_up
from perch_jax.estimation.tree import SceneTree
from perch_jax.geometry.render import render_full
from perch_jax.scoring.scorer import ScoreRequest

VISIB_DELTA = 0.015


def visible_fractions(ds, s, i, gts):
    cam, _ = ds.camera(s, i)
    d_obs = ds.depth(s, i)
    out = []
    for g in gts:
        d = render_full(ds.load_model(g.obj_id).render.meshlets, g.pose[None], cam)[0]
        drawn = d > 0
        vis = drawn & ((d_obs <= 0) | (d <= d_obs + VISIB_DELTA))
        out.append((float(vis.sum() / max(drawn.sum(), 1)), vis))
    return out


def alone_cost(tree, name, pose):
    """(cost, terms) of one pose scored alone against the frame, as the root's successors are."""
    res = tree.scorer.score(ScoreRequest(tree.scene, name, pose[None], clutter=True))
    k = {kk: np.asarray(v) for kk, v in res.counts.items()}
    return float(tree.edge_costs(k, None)[0]), {kk: int(v[0]) for kk, v in k.items()}


def diagnose_frame(ds, s, i, cfg, say, diagnose=True):
    gts = ds.ground_truth(s, i)
    ids = [g.obj_id for g in gts]
    t0 = time.perf_counter()
    res, ests, dt = estimate_image(ds, s, i, ids, cfg, progress=say)
    vis = visible_fractions(ds, s, i, gts)
    # the set-up again, to look at what reached the search (the grid methods' set-up)
    models = {oid: ds.load_model(oid) for oid in set(ids)}
    tree = None if not diagnose else SceneTree(set_up(ds.observation(s, i), [models[o] for o in ids], cfg))
    rows = []
    by_id = {e.obj_id: e for e in ests}
    for g, (vf, vmask) in zip(gts, vis):
        m = models[g.obj_id]
        diam = ds.model_info(g.obj_id).diameter
        pts = model_points(m)
        e = by_id.get(g.obj_id)
        adds = M.adds(pts, e.pose, g.pose) / diam if e is not None else None
        row = {"scene": s, "im": i, "obj_id": g.obj_id, "model": m.name, "visible": round(vf, 3), "found": adds is not None and adds < 0.1}
        row["adds_d"] = None if adds is None else round(adds, 3)
        rows.append(row)
        if tree is None:
            continue
        kept = tree.problem.pre.objects
        row["points_kept"] = round(float((kept & vmask).sum() / max(vmask.sum(), 1)), 3)
        c = tree.cand.get(m.name)
        if c is not None:
            sub = np.linspace(0, len(pts) - 1, min(len(pts), 300)).astype(int)
            per = nearest_point_errors(pts[sub], c["camera"], g.pose)
            j = int(np.argmin(per))
            row["best_hypothesis_adds_d"] = round(float(per[j]) / diam, 3)
            row["cost_best_hypothesis"], _ = alone_cost(tree, m.name, c["camera"][j])
            row["hypotheses"] = int(c["n"])
        row["cost_true"], row["terms_true"] = alone_cost(tree, m.name, g.pose)
        if e is not None:
            row["cost_answer"], row["terms_answer"] = alone_cost(tree, m.name, e.pose)
    frame = {
        "scene": s,
        "im": i,
        "status": res.status,
        "seconds": round(dt, 1),
        "total_s": round(time.perf_counter() - t0, 1),
        "stats": res.stats,
    }
    return frame, rows


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--real", default=str(pathlib.Path(__file__).resolve().parents[2] / "shared" / "real"))
    p.add_argument("--time-limit", type=float, default=60.0)
    p.add_argument("--method", default="cperch")
    p.add_argument("--json")
    p.add_argument("--config", default="{}", help="JSON of EstimatorConfig fields, e.g. '{\"max_lift\": 0.015}'")
    p.add_argument(
        "--no-diagnosis", action="store_true", help="only estimate and measure (no second set-up); ransac methods never diagnose"
    )
    p.add_argument("--datasets", help="only these subfolders of --real, comma-separated (e.g. lmo)")
    p.add_argument("--warmup", help="first estimate every image of this other BOP dataset (e.g. perch-jax synth's), untimed")
    a = p.parse_args()
    root = pathlib.Path(a.real)
    if not root.is_dir():
        print(f"no real frames at {root}; nothing to do", file=sys.stderr)
        return 0
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    if a.warmup:  # a process that has served other frames, as a long-running service has
        cfg = EstimatorConfig(**({"method": a.method, "time_limit": a.time_limit} | json.loads(a.config)))
        say(f"warm-up on {a.warmup}: {warm_up(a.warmup, cfg):.0f} s")
    out = []
    only = set(a.datasets.split(",")) if a.datasets else None
    for sub in sorted(d for d in root.iterdir() if (d / "models").is_dir() and (only is None or d.name in only)):
        ds = BopDataset(sub)
        for s in ds.scene_ids():
            for i in ds.image_ids(s):
                cfg = EstimatorConfig(**({"method": a.method, "time_limit": a.time_limit} | json.loads(a.config)))
                try:
                    diagnose = not a.no_diagnosis and not cfg.method.startswith("ransac")
                    frame, rows = diagnose_frame(ds, s, i, cfg, say, diagnose)
                except Exception as e:
                    frame, rows = {"scene": s, "im": i, "error": f"{type(e).__name__}: {e}"}, []
                frame["dataset"] = sub.name
                out.append({"frame": frame, "objects": rows})
                print(json.dumps(out[-1]["frame"], default=str), flush=True)
                for r in rows:
                    print("  " + json.dumps(r), flush=True)
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
