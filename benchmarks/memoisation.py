"""Memoised counts (SceneTree.reuse) against full rescoring, side by side, on a BOP dataset.

    python benchmarks/memoisation.py --bop DIR --scenes 6,7 [--method cperch] [--expansions 40]

For each image the same search runs twice with a fixed expansion budget (no time limit, so both
take exactly the same path): once scoring every successor against the composed parent depth, once
reusing the parent's counts for candidates drawn outside the new object's image box. Prints the
hypotheses scored and the search seconds of both (after one untimed warm-up run per image, so that
neither pays for compiling), and checks that the answers are identical.
"""

import argparse
import json
import time

import numpy as np

from perch_jax.data.bop import BopDataset
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.estimator import search
from perch_jax.estimation.problem import set_up
from perch_jax.estimation.tree import SceneTree


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--bop", required=True)
    p.add_argument("--scenes", default="6,7")
    p.add_argument("--method", default="cperch")
    p.add_argument("--expansions", type=int, default=40)
    a = p.parse_args()
    ds = BopDataset(a.bop)
    rows = []
    for s in (int(x) for x in a.scenes.split(",")):
        objs = [ds.load_model(g.obj_id) for g in ds.ground_truth(s, 0)]
        cfg = EstimatorConfig(method=a.method, time_limit=None, max_expansions=a.expansions)
        P = SceneTree(set_up(ds.observation(s, 0), objs, cfg))
        out = {}
        for reuse in (False, True, False, True):  # the first pair warms the compile caches
            P.forget()
            P.reuse = reuse
            t0 = time.perf_counter()
            res, _ = search(P, cfg.alpha, None)
            out[reuse] = (res, P.hypotheses_scored, time.perf_counter() - t0)
        (a_res, a_n, a_t), (b_res, b_n, b_t) = out[False], out[True]
        same = a_res.cost == b_res.cost and a_res.path == b_res.path
        rows.append(
            {"scene": s, "objects": len(objs), "expanded": a_res.stats.expanded, "identical": same,
             "full": {"hypotheses": a_n, "search_s": round(a_t, 2)}, "memoised": {"hypotheses": b_n, "search_s": round(b_t, 2)}}
        )  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
        if not same:
            raise SystemExit("memoised search differs from full rescoring")
    n = np.array([[r["full"]["hypotheses"], r["memoised"]["hypotheses"]] for r in rows], float)
    t = np.array([[r["full"]["search_s"], r["memoised"]["search_s"]] for r in rows], float)
    print(f"hypotheses scored: {n[:, 1].sum() / n[:, 0].sum():.2f} of full; search time: {t[:, 1].sum() / t[:, 0].sum():.2f} of full")


if __name__ == "__main__":
    main()
