"""Estimation on a BOP dataset (e.g. one written by ``perch-jax synth``): every image, one method.

    python benchmarks/estimation.py --bop DIR --method cperch [--time-limit 30] [--w 3] --out results.csv

Objects to find are the ground truth's ids (PERCH knows which objects are present). Writes the
BOP results CSV (time = seconds for the image), then prints ``perch-jax eval``'s tables.
"""

import argparse
import json
import sys
import time

from perch_jax.bop import BopDataset, write_results
from perch_jax.estimate_cli import run_image
from perch_jax.evaluate import evaluate, format_tables
from perch_jax.perch import EstimatorConfig


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--bop", required=True)
    p.add_argument("--method", default="cperch")
    p.add_argument("--time-limit", type=float, default=30.0)
    p.add_argument("--w", type=float, default=3.0)
    p.add_argument("--alpha", type=float, default=0.5)
    p.add_argument("--scenes", type=int, default=None, help="only the first N scenes")
    p.add_argument("--out", required=True)
    p.add_argument("--json", help="also write the eval summary here")
    a = p.parse_args()
    ds = BopDataset(a.bop)
    ests, times = [], []
    scenes = ds.scene_ids()[: a.scenes] if a.scenes else ds.scene_ids()
    t0 = time.time()
    for s in scenes:
        for i in ds.image_ids(s):
            ids = [g.obj_id for g in ds.ground_truth(s, i)]
            cfg = EstimatorConfig(method=a.method, time_limit=a.time_limit, w=a.w, alpha=a.alpha)
            res, e, dt = run_image(ds, s, i, ids, cfg)
            ests += e
            times.append(dt)
            print(
                f"scene {s} image {i}: {len(ids)} objects, {res.status}, {dt:.1f} s, not found {res.stats.get('not_found')}",
                file=sys.stderr,
                flush=True,
            )
            write_results(a.out, ests)
    summary, _ = evaluate(a.bop, a.out, vsd=False)
    summary["method"] = a.method
    summary["wall_s"] = round(time.time() - t0, 1)
    print(format_tables(summary))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(summary, f)


if __name__ == "__main__":
    main()
