"""Thesis Fig. 8.5 on sliding-tile puzzles: out-of-scale inadmissible heuristics hurt original MHA*, not MHA*++.

    python benchmarks/sliding_tiles.py [--n 7] [--instances 20] [--w 10] [--time 5] [--steps 150] [--scales 1,5,10,100] [--json]

For every instance and every scale factor, the 8 database heuristics (benchmarks.tiles) are
multiplied by the factor; original MHA* (w2 = min(2, sqrt(w)), w1 = w / w2, heuristics built
with w1) and MHA*++ (heuristics built with w) get the same time limit; each database target has
its stored path to the goal as a shortcut edge; the table counts instances solved within it.
MHA*++ runs with greedy ranking (h_i alone, invariant to the heuristics' scale) and with the
thesis's g + h ranking. Weighted A* with the
anchor heuristic alone is the reference that original MHA* degrades towards.
"""

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

from perch_jax.search import Limits, astar, improved_mha_star, mha_star

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))
from benchmarks.tiles import database_heuristics, random_instance  # noqa: E402


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=7)
    p.add_argument("--instances", type=int, default=20)
    p.add_argument("--w", type=float, default=10.0)
    p.add_argument("--time", type=float, default=5.0)
    p.add_argument("--scales", default="1,5,10,100")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=150, help="scramble: random-walk length (0: 60 n^2, fully scrambled)")
    p.add_argument("--no-shortcuts", action="store_true", help="do not give database targets their stored path")
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    scales = [float(x) for x in a.scales.split(",")]
    w2 = min(2.0, math.sqrt(a.w))
    w1 = a.w / w2
    solved = {("wastar", 1.0): 0, ("wastar w1", 1.0): 0}
    solved.update({(alg, s): 0 for s in scales for alg in ("mha", "mha++", "mha++ g+h")})
    t0 = time.time()
    for k in range(a.instances):
        P = random_instance(a.n, np.random.default_rng(a.seed * 1000 + k), steps=a.steps or None)
        lim = Limits(time=a.time)
        solved[("wastar", 1.0)] += astar(P, P.h, w=a.w, limits=lim).solved
        solved[("wastar w1", 1.0)] += astar(P, P.h, w=w1, limits=lim).solved
        for s in scales:
            # Original MHA*: its key g + w1 * h_i should be g + scale * (w1 h0(s, tc) + k(tc)).
            h0, hs, Q = database_heuristics(P, np.random.default_rng(k), w=w1, scale=s, shortcuts=not a.no_shortcuts)
            solved[("mha", s)] += mha_star(Q, h0, [lambda x, f=f: f(x) / w1 for f in hs], w1=w1, w2=w2, limits=lim).solved
            h0, hs, Q = database_heuristics(P, np.random.default_rng(k), w=a.w, scale=s, shortcuts=not a.no_shortcuts)
            solved[("mha++", s)] += improved_mha_star(Q, h0, hs, w=a.w, variant="plus", rank="greedy", limits=lim).solved
            h0, hs, Q = database_heuristics(P, np.random.default_rng(k), w=a.w, scale=s, shortcuts=not a.no_shortcuts)
            solved[("mha++ g+h", s)] += improved_mha_star(Q, h0, hs, w=a.w, variant="plus", rank="additive", limits=lim).solved
        print(f"instance {k + 1}/{a.instances}: {time.time() - t0:.0f} s {solved}", flush=True)
    rows = {f"x{s:g}": {k: solved[(k, s)] for k in ("mha", "mha++", "mha++ g+h")} for s in scales}
    out = {
        "n": a.n,
        "instances": a.instances,
        "w": a.w,
        "time_limit_s": a.time,
        "steps": a.steps,
        "shortcuts": not a.no_shortcuts,
        "wastar": solved[("wastar", 1.0)],
        "wastar_w1": solved[("wastar w1", 1.0)],
        "solved": rows,
    }
    if a.json:
        print(json.dumps(out))
    else:
        print(
            f"{a.n}x{a.n} puzzles, {a.instances} instances, w = {a.w}, {a.time} s each; weighted A*: {out['wastar']} solved (w), {out['wastar_w1']} (w1 = {w1:g})"
        )
        print("scale   original MHA*   MHA*++ (greedy rank)   MHA*++ (g + h rank)")
        for s, r in rows.items():
            print(f"{s:6s} {r['mha']:14d} {r['mha++']:22d} {r['mha++ g+h']:21d}")


if __name__ == "__main__":
    main()
