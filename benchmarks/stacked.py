"""RANSAC-Tree on stacked 6-DoF scenes (issue 13's bar): recall, the greedy baseline, the PAC bound.

    python benchmarks/stacked.py --bop DIR [--scenes 30] [--source drawn|ppf|fpfh] [--time-limit 60]
        [--inliers 0.5] [--matches 60] [--config JSON] [--no-greedy | --greedy-only] [--diagnose] [--only 3,24] [--json out.json]

DIR is a BOP folder of ``perch-jax synth --scene stacked`` (it is generated there when absent:
``--generate N`` scenes, seed 11, 3-5 YCB-V objects, 0-2 clutter, no walls). Per scene both
``ransac-tree`` and its greedy baseline ``ransac-greedy`` (each object at its candidate cheapest
alone) run on the same correspondences:

- ``drawn``: ``--matches`` matches per object drawn from the ground truth with ``--inliers``
  inlier ratio (wrong ones paired with random observed points);
- ``ppf`` / ``fpfh``: the geometric sources of ``perch_jax.estimation.descriptors``.

Printed: ADD-S < 0.1 d recall of both over the BOP targets (objects at least 10 % visible, per
the generator's scene_gt_info) and over the occluded ones among them (visible fraction < 0.7), and for every episode k the share of scenes
whose incumbent after episode k has every target right against the mean Eq. 6.1 bound reported
at episode k (the bound is over the triplets drawn: it lower-bounds the chance that each object
had a triplet of inliers, not that the search returned the truth); mean seconds and candidates
scored (rendered alone or given placed objects) per scene. ``--diagnose``: per target, the least
ADD-S over every candidate its model had at the end, and of the missed targets how many had one
within 0.1 d (the search or the cost missed it) and how many had none (the candidates did).
``--config '{"edge_search": "aee"}'`` compares the tree's edge searches.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib
import time

import numpy as np

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset
from perch_jax.data.evaluate import VISIB_GT_MIN, model_points
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.correspondences import drawn_from_truth
from perch_jax.estimation.estimator import estimate
from perch_jax.geometry.volume import sample_surface

OCCLUDED = 0.7


def correspondences(source, ds, s, gts, models, args, rng):
    if source == "drawn":
        obs = ds.observation(s, 0)
        cloud = obs.camera.backproject(obs.depth)[obs.depth > 0]
        return [
            drawn_from_truth(
                models[g.obj_id].name,
                sample_surface(models[g.obj_id].mesh, 1000, np.random.default_rng(1))[0],
                g.pose,
                args.matches,
                args.inliers,
                rng,
                scene_points=cloud,
            )  # fmt: skip
            for g in gts
        ]
    return None  # the estimator's geometric source (config "geometric")


def errors(gts, models, objects) -> list[float]:
    out = []
    for g in gts:
        m = models[g.obj_id]
        pts = model_points(m)
        e = [
            M.adds(pts, np.asarray(o["pose"] if isinstance(o, dict) else o.pose), g.pose) / m.diameter
            for o in objects
            if (o["model"] if isinstance(o, dict) else o.model) == m.name
        ]
        out.append(min(e) if e else float("inf"))
    return out


@contextlib.contextmanager
def _trees():
    """The RansacTree objects built inside (to read their candidates after the run)."""
    from perch_jax.estimation import ransac_tree as RT

    trees, orig = [], RT.RansacTree.__init__

    def spy(self, *a, **k):
        orig(self, *a, **k)
        trees.append(self)

    RT.RansacTree.__init__ = spy
    try:
        yield trees
    finally:
        RT.RansacTree.__init__ = orig


def best_candidates(tree, gts, models) -> list[float]:
    """Per ground-truth object, the least ADD-S / d over every candidate its model had at the end."""
    out = []
    for g in gts:
        m = models[g.obj_id]
        poses = [p for cs in tree.sets.get(m.name, []) for p in cs.poses]
        pts = model_points(m)
        out.append(min((M.adds(pts, p, g.pose) / m.diameter for p in poses), default=float("inf")))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bop", required=True)
    ap.add_argument("--generate", type=int, default=30)
    ap.add_argument("--scenes", type=int, default=30)
    ap.add_argument("--source", default="drawn", choices=["drawn", "ppf", "fpfh"])
    ap.add_argument("--inliers", type=float, default=0.5)
    ap.add_argument("--matches", type=int, default=60)
    ap.add_argument("--time-limit", type=float, default=60.0, help="seconds (the config may set time_limit null: none)")
    ap.add_argument("--config", default="{}", help="JSON of EstimatorConfig fields for both methods")
    ap.add_argument("--no-greedy", action="store_true")
    ap.add_argument("--greedy-only", action="store_true", help="only the greedy baseline (no tree search)")
    ap.add_argument("--diagnose", action="store_true", help="per missed object: had the tree a candidate within 0.1 d?")
    ap.add_argument(
        "--only", help="comma-separated scene ids to estimate (the draws of the others still made, so each scene's are the full run's)"
    )
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    only = None if args.only is None else {int(x) for x in args.only.split(",")}
    root = pathlib.Path(args.bop)
    if not root.exists():
        from perch_jax.data.synth import SynthConfig, generate

        generate(root, SynthConfig(scenes=args.generate, objects=(3, 5), clutter=(0, 2), seed=11, wall_probability=0.0, scene="stacked"))
    ds = BopDataset(root)
    extra = json.loads(args.config)
    if args.source != "drawn":
        extra.setdefault("geometric", args.source)
    rng = np.random.default_rng(0)
    rows = []
    for s in ds.scene_ids()[: args.scenes]:
        gts = ds.ground_truth(s, 0)
        models = {g.obj_id: ds.load_model(g.obj_id) for g in gts}
        corr = correspondences(args.source, ds, s, gts, models, args, rng)
        if only is not None and s not in only:
            continue
        objs = [models[g.obj_id] for g in gts]
        row = {"scene": s, "visible": [g.visib_fract for g in gts], "models": [models[g.obj_id].name for g in gts]}
        for method in (() if args.greedy_only else ("ransac-tree",)) + (() if args.no_greedy else ("ransac-greedy",)):
            inc = []
            cfg = EstimatorConfig(**({"method": method, "time_limit": args.time_limit} | extra))
            t0 = time.perf_counter()
            with _trees() as trees:
                res = estimate(
                    ds.observation(s, 0), objs, cfg, correspondences=corr, camera_from_table=ds.table(s, 0), on_incumbent=inc.append
                )
            row[method] = {
                "errors": errors(gts, models, res.objects),
                "seconds": time.perf_counter() - t0,
                "status": res.status,
                "cost": res.cost,
                "scored": res.stats.get("hypotheses_scored"),  # candidates rendered and scored (alone or given objects)
                "setup_seconds": res.stats.get("setup_seconds"),
            }
            if method == "ransac-tree" and args.diagnose and trees:
                row[method]["best_candidate"] = best_candidates(trees[0], gts, models)
            if method == "ransac-tree":
                eps = res.stats["episodes"]
                target = [g.visib_fract is None or g.visib_fract >= VISIB_GT_MIN for g in gts]
                ok_at = []
                for e in eps:
                    cur = [x for x in inc if x["episode"] <= e["episode"]]
                    err = errors(gts, models, cur[-1]["objects"]) if cur else [float("inf")] * len(gts)
                    ok_at.append(all(v < 0.1 for v, t in zip(err, target) if t))  # every target right
                row[method]["episodes"] = [{"pac": e["pac"], "all_right": ok} for e, ok in zip(eps, ok_at)]
                row[method]["inlier_ratios"] = res.stats["pac"]["inlier_ratios"]
        rows.append(row)
        g = row.get("ransac-greedy")
        r = row.get("ransac-tree", g)  # --greedy-only: the greedy run's seconds and errors
        print(
            f"scene {s}: "
            + (f"tree {sum(e < 0.1 for e in r['errors'])}/{len(gts)}" if "ransac-tree" in row else "")
            + (f" greedy {sum(e < 0.1 for e in g['errors'])}/{len(gts)}" if g else "")
            + f" [{r['seconds']:.1f} s, {len(r.get('episodes', []))} episodes, {r['status']}] visible {' '.join(f'{v:.2f}' for v in row['visible'])}"
            f" errors {' '.join(f'{e:.3f}' for e in r['errors'])}"
            + (f" best candidates {' '.join(f'{e:.3f}' for e in r['best_candidate'])}" if "best_candidate" in r else ""),
            flush=True,
        )
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=1, default=float))

    def recall(method, occluded=False):
        """Over the BOP targets (visible fraction >= 0.1), or the occluded ones among them."""
        hits = [
            e < 0.1
            for r in rows
            if method in r
            for e, v in zip(r[method]["errors"], r["visible"])
            if (v is None or v >= VISIB_GT_MIN) and (not occluded or (v is not None and v < OCCLUDED))
        ]
        return sum(hits), len(hits)

    for method in ("ransac-tree", "ransac-greedy"):
        if not any(method in r for r in rows):
            continue
        a, n = recall(method)
        b, m = recall(method, True)
        print(f"{method}: recall {a}/{n} = {a / max(n, 1):.3f}; occluded (0.1 <= visible < {OCCLUDED}) {b}/{m} = {b / max(m, 1):.3f}")
        rs = [r[method] for r in rows if method in r]
        print(
            f"  seconds per scene: mean {np.mean([x['seconds'] for x in rs]):.1f}, median {np.median([x['seconds'] for x in rs]):.1f}"
            f"; candidates scored per scene: mean {np.mean([x['scored'] or 0 for x in rs]):.0f}"
        )
    if args.diagnose and not args.greedy_only:  # a miss is the candidates' (none within 0.1 d) or the search's / cost's
        miss = [
            (bc < 0.1)
            for r in rows
            for e, bc, v in zip(r["ransac-tree"]["errors"], r["ransac-tree"].get("best_candidate", []), r["visible"])
            if (v is None or v >= VISIB_GT_MIN) and e >= 0.1
        ]
        print(
            f"missed targets: {len(miss)}; with a candidate within 0.1 d (search or cost): {sum(miss)}; without (candidates): {len(miss) - sum(miss)}"
        )
    if args.greedy_only:
        return 0
    k = max(len(r["ransac-tree"]["episodes"]) for r in rows)
    print("episode | scenes | all right | mean PAC bound")
    for e in range(k):
        at = [r["ransac-tree"]["episodes"][min(e, len(r["ransac-tree"]["episodes"]) - 1)] for r in rows]
        print(f"{e} | {len(at)} | {np.mean([x['all_right'] for x in at]):.3f} | {np.mean([x['pac'] or 0 for x in at]):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
