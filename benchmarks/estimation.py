"""Estimation on a BOP dataset (e.g. one written by ``perch-jax synth``): every image, one or more methods.

    python benchmarks/estimation.py --bop DIR --method cperch[,greedy,...] [--time-limit 30] [--w 3]
        [--warmup DIR2] --out results_{method}.csv [--json summary_{method}.json]

Objects to find are the ground truth's ids (PERCH knows which objects are present). Writes the
BOP results CSV (time = seconds for the image), then prints ``perch-jax eval``'s tables. Several
methods run in turn in one process; ``{method}`` in --out / --json is replaced by each.

Times are wall clock per image, everything included. A fresh process also compiles the scorer's
programs for every new shape it meets; ``--warmup DIR2`` first estimates every image of another
dataset (untimed, with --warmup-method, default cperch), so the timings are those of a process that has served
other images already, as a long-running service has.
"""

import argparse
import json
import sys
import time

from perch_jax.data.bop import BopDataset, write_results
from perch_jax.data.evaluate import evaluate, format_tables
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.dataset import estimate_image, warm_up


def run_method(ds, scenes, method, a, out):
    ests = []
    for s in scenes:
        for i in ds.image_ids(s):
            ids = [g.obj_id for g in ds.ground_truth(s, i)]
            cfg = EstimatorConfig(**({"method": method, "time_limit": a.time_limit, "w": a.w, "alpha": a.alpha} | json.loads(a.config)))
            res, e, dt = estimate_image(ds, s, i, ids, cfg)
            ests += e
            print(
                f"{method} scene {s} image {i}: {len(ids)} objects, {res.status}, {dt:.1f} s (set-up {res.stats.get('setup_seconds', 0):.1f} s), not found {res.stats.get('not_found')}, not polished {res.stats.get('unpolished', [])}",
                file=sys.stderr,
                flush=True,
            )
            write_results(out, ests)
    return ests


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--bop", required=True)
    p.add_argument("--method", default="cperch", help="one method or several, comma-separated")
    p.add_argument("--time-limit", type=float, default=30.0)
    p.add_argument("--w", type=float, default=None, help="the first search's w (default: the library's, 10 for the tree methods)")
    p.add_argument("--alpha", type=float, default=0.5)
    p.add_argument("--scenes", type=int, default=None, help="only the first N scenes")
    p.add_argument("--config", default="{}", help="JSON of further EstimatorConfig fields, e.g. '{\"max_lift\": 0}'")
    p.add_argument("--out", required=True, help="results CSV ({method} is replaced by the method)")
    p.add_argument("--json", help="also write the eval summary here ({method} likewise)")
    p.add_argument("--warmup", help="first estimate every image of this other dataset, untimed (see above)")
    p.add_argument("--warmup-method", default="cperch")
    a = p.parse_args()
    methods = [m.strip() for m in a.method.split(",") if m.strip()]
    if len(methods) > 1 and "{method}" not in a.out:
        p.error("--out must contain {method} when several methods run")
    if a.warmup:
        cfg = EstimatorConfig(
            **({"method": a.warmup_method, "time_limit": a.time_limit, "w": a.w, "alpha": a.alpha} | json.loads(a.config))
        )
        print(f"warm-up on {a.warmup}: {warm_up(a.warmup, cfg):.0f} s", file=sys.stderr, flush=True)
    ds = BopDataset(a.bop)
    scenes = ds.scene_ids()[: a.scenes] if a.scenes else ds.scene_ids()
    for method in methods:
        out = a.out.replace("{method}", method)
        t0 = time.time()
        run_method(ds, scenes, method, a, out)
        summary, _ = evaluate(a.bop, out, vsd=False)
        summary["method"] = method
        summary["wall_s"] = round(time.time() - t0, 1)
        summary["warmup"] = a.warmup
        print(f"== {method}")
        print(format_tables(summary), flush=True)
        if a.json:
            with open(a.json.replace("{method}", method), "w") as f:
                json.dump(summary, f)


if __name__ == "__main__":
    main()
