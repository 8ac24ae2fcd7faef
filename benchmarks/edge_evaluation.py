"""Thesis Table 7.2 in direction: ESP*+AEE* (A1) against Lazy WA* with w = 1 (A2) on 2D grid navigation.

    python benchmarks/edge_evaluation.py [--trials 100] [--quick] [--size 100] [--groups 15]
        [--te 500,100,10] [--pe 0.75,0.5,0.25] [--t-cheap 1e-5] [--clock cpu|wall] [--json out.json]

Domain (Sec. 7.6.2): a size x size 4-connected grid, unit move costs, random rectangular obstacles
(known), and ``--groups`` circular regions; the edges touching a region form its edge group
(an edge touching several belongs to the lowest-numbered), existing with probability P_E, all
groups independently. A trial is a map (obstacles, regions, a realisation of the groups) and a
start-goal pair outside the regions, connected on the optimistic map (every group present);
``--trials`` N uses ceil(N / 10) maps with min(N, 10) pairs each (100: 10 x 10, as the thesis).
The same maps, pairs and uniform draws (group exists iff u < P_E) serve every setting. Both
algorithms get the admissible heuristic: Dijkstra from the goal on the optimistic map (computed
once per goal, outside the timed planning, as it is the same for both).

Evaluation cost, on a VIRTUAL clock (nothing sleeps): the first evaluation of a group costs T_E;
every later evaluation of an edge of an evaluated group and every evaluation of a deterministic edge
costs ``--t-cheap``. Planning time = the algorithm's own measured computation time (``--clock``:
"cpu" = process CPU time, the default, because this benchmark is meant to run niced on a shared
machine where wall time would mostly measure waiting; "wall" = perf_counter) + the sum of the
simulated evaluation times it incurred. A1 = perch_jax.search.esp.aee_star with the thesis's
meta-algorithm (search while its cumulative time <= cumulative evaluation time, measured on the same
clocks; AEE* is told T_E per evaluation); it trusts p = 1 edges and evaluates one edge per group.
A2 = lazy_weighted_astar(w=1), the original algorithm, which passes every edge it relies on to the
oracle. Both are optimal; they must agree on the cost in every trial (checked, and against an
independent Dijkstra on the realised graph); disagreements make the exit status 1.
Speedup = time(A2) / time(A1) per trial, summarised by the geometric mean (arithmetic in parentheses).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from perch_jax.search.esp import Edge, aee_star, lazy_weighted_astar

MOVES = ((0, 1), (1, 0), (0, -1), (-1, 0))


def make_map(rng, n: int, n_groups: int, n_pairs: int, radii=(0.05, 0.10)):
    """Obstacles, region of each cell (-1: none; the lowest region holding it), start-goal pairs, u draws."""
    free = np.ones((n, n), bool)
    for _ in range(int(0.35 * n)):
        r, c = rng.integers(0, n, 2)
        h, w = rng.integers(1, max(2, n // 12) + 1, 2)
        free[r : r + h, c : c + w] = False
    region = np.full((n, n), -1)
    rr, cc = np.mgrid[0:n, 0:n]
    for k in range(n_groups):
        radius = rng.uniform(*radii) * n
        cr, ccol = rng.uniform(radius, n - radius, 2)
        inside = ((rr - cr) ** 2 + (cc - ccol) ** 2 <= radius**2) & (region < 0)
        region[inside] = k
    comp = components(free, n)
    ok = np.flatnonzero((free & (region < 0)).ravel())
    pairs = []
    while len(pairs) < n_pairs:
        s, g = (int(x) for x in rng.choice(ok, 2))
        if comp[s] == comp[g] and abs(s // n - g // n) + abs(s % n - g % n) >= n // 2:
            pairs.append((s, g))
    return {"free": free, "region": region, "pairs": pairs, "u": rng.random(n_groups), "n": n}


def moves(free, n):
    """(cell a, cell b) for every directed 4-connected move between free cells."""
    out = []
    for dr, dc in MOVES:
        a = np.argwhere(free[max(0, -dr) : n - max(0, dr), max(0, -dc) : n - max(0, dc)]) + [max(0, -dr), max(0, -dc)]
        b = a + [dr, dc]
        keep = free[b[:, 0], b[:, 1]]
        out.append((a[keep, 0] * n + a[keep, 1], b[keep, 0] * n + b[keep, 1]))
    return np.concatenate([x[0] for x in out]), np.concatenate([x[1] for x in out])


def components(free, n):
    from scipy.sparse.csgraph import connected_components

    a, b = moves(free, n)
    m = coo_matrix((np.ones(len(a)), (a, b)), shape=(n * n, n * n))
    return connected_components(m, directed=False)[1]


def edge_lists(M, p_e: float):
    """Per cell, its out-edges; an edge touching region k is in group k with prior p_e."""
    n, reg = M["n"], M["region"].ravel()
    a, b = moves(M["free"], n)
    adj: list = [[] for _ in range(n * n)]
    for x, y in zip(a.tolist(), b.tolist()):
        ks = [k for k in (reg[x], reg[y]) if k >= 0]
        adj[x].append(Edge(x, y, 1.0, p_e, int(min(ks))) if ks else Edge(x, y, 1.0))
    return [tuple(e) for e in adj], (a, b)


def optimistic_h(M, ab, goal):
    n = M["n"]
    a, b = ab
    m = coo_matrix((np.ones(len(a)), (b, a)), shape=(n * n, n * n)).tocsr()  # reversed: distances to the goal
    return dijkstra(m, indices=goal).tolist()


def realised_cost(M, adj, exists, s, g):
    """Dijkstra (scipy) from s on the realised graph: the edges with p = 1 or an existing group."""
    n = M["n"]
    es = [e for out in adj for e in out if e.p >= 1.0 or exists[e.group]]
    m = coo_matrix(([e.cost for e in es], ([e.source for e in es], [e.target for e in es])), shape=(n * n, n * n)).tocsr()
    return float(dijkstra(m, indices=s)[g])


class Grid:
    """The EdgeProblem: out-edges by cell; the oracle charges the virtual clock."""

    def __init__(self, adj, start, goal, exists, t_e, t_cheap):
        self.adj, self.start, self.goal, self.exists = adj, start, goal, exists
        self.t_e, self.t_cheap, self.virtual, self.revealed = t_e, t_cheap, 0.0, set()

    def out_edges(self, x):
        return self.adj[x]

    def evaluate(self, e: Edge) -> bool:
        if e.p >= 1.0:
            self.virtual += self.t_cheap
            return True
        if e.group in self.revealed:
            self.virtual += self.t_cheap
        else:
            self.revealed.add(e.group)
            self.virtual += self.t_e
        return bool(self.exists[e.group])


def solve(name, P, h, te, clock):
    if name == "A1":
        return aee_star(P, h, eval_time=te, clock=clock)
    return lazy_weighted_astar(P, h, w=1.0, prefer_certain=name == "A3", clock=clock)


def gm(xs):
    return math.exp(sum(math.log(x) for x in xs) / len(xs))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--quick", action="store_true", help="4 trials (2 maps x 2 pairs)")
    ap.add_argument("--size", type=int, default=100)
    ap.add_argument("--groups", type=int, default=15)
    ap.add_argument("--te", default="500,100,10", help="T_E values, ms")
    ap.add_argument("--pe", default="0.75,0.5,0.25")
    ap.add_argument("--radius", default="0.10,0.20", help="region radii, uniform in this range, as fractions of --size")
    ap.add_argument("--t-cheap", type=float, default=1e-5, help="seconds per cheap evaluation")
    ap.add_argument("--clock", choices=["cpu", "wall"], default="cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write per-trial records and the summary here")
    a = ap.parse_args()
    trials = 4 if a.quick else a.trials
    per_map = 2 if a.quick else min(trials, 10)
    n_maps = 2 if a.quick else math.ceil(trials / per_map)
    tes = [float(x) / 1000 for x in a.te.split(",")]
    pes = [float(x) for x in a.pe.split(",")]
    clock = time.process_time if a.clock == "cpu" else time.perf_counter
    recs = []
    t0 = time.time()
    for mi in range(n_maps):
        M = make_map(np.random.default_rng([a.seed, mi]), a.size, a.groups, per_map, [float(x) for x in a.radius.split(",")])
        for pe in pes:
            adj, ab = edge_lists(M, pe)
            exists = {k: bool(M["u"][k] < pe) for k in range(a.groups)}
            for pi, (s, g) in enumerate(M["pairs"]):
                if mi * per_map + pi >= trials and not a.quick:
                    break
                h = optimistic_h(M, ab, g)
                ref = realised_cost(M, adj, exists, s, g)
                hf = h.__getitem__
                for te in tes:
                    row = {"map": mi, "pair": pi, "P_E": pe, "T_E": te, "reference": ref}
                    for name in ("A1", "A2", "A3"):
                        P = Grid(adj, s, g, exists, te, a.t_cheap)
                        r = solve(name, P, hf, te, clock)
                        st = r.stats
                        row[name] = {
                            "cost": r.cost,
                            "status": r.status,
                            "time": st.search_seconds + P.virtual,
                            "search_s": st.search_seconds,
                            "virtual_s": P.virtual,
                            "groups": st.group_evaluations,
                            "evals": st.evaluations,
                            "expansions": st.expansions,
                        }
                    recs.append(row)
        print(f"map {mi + 1}/{n_maps}: {len(recs)} runs, {time.time() - t0:.0f} s wall", file=sys.stderr, flush=True)
    summary, bad = summarise(recs, tes, pes)
    n_trials = len({(r["map"], r["pair"]) for r in recs})
    head = (
        f"{n_trials} trials per setting ({n_maps} maps x up to {per_map} start-goal pairs), {a.size}x{a.size} grid, "
        f"{a.groups} groups, t_cheap = {a.t_cheap * 1e6:g} us, clock = {a.clock}; planning time = measured "
        f"{'CPU' if a.clock == 'cpu' else 'wall'} time of the algorithm + simulated (virtual) evaluation time."
    )
    print(head)
    print(table(summary, tes, pes))
    agree = sum(1 for r in recs if r["A1"]["cost"] == r["A2"]["cost"] == r["A3"]["cost"])
    ref_ok = sum(1 for r in recs if r["A1"]["cost"] == r["reference"] == r["A2"]["cost"] == r["A3"]["cost"])
    unreach = sum(1 for r in recs if r["reference"] == math.inf)
    print(
        f"\nA1, A2 and A3 agree on the optimal cost in {agree}/{len(recs)} runs; all equal the independent Dijkstra in {ref_ok}/{len(recs)}; {unreach} runs have no path (all must report failure)."
    )
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"args": vars(a), "summary": summary, "trials": recs, "agree": agree, "runs": len(recs)}, f, indent=1, default=str)
    sys.exit(1 if bad or ref_ok != len(recs) else 0)


def summarise(recs, tes, pes):
    out, bad = {}, 0
    for pe in pes:
        for te in tes:
            rs = [r for r in recs if r["P_E"] == pe and r["T_E"] == te]
            if not rs:
                continue
            bad += sum(1 for r in rs if not r["A1"]["cost"] == r["A2"]["cost"] == r["A3"]["cost"])
            sp = [r["A2"]["time"] / r["A1"]["time"] for r in rs]
            sp3 = [r["A3"]["time"] / r["A1"]["time"] for r in rs]
            out[f"{pe}/{te}"] = {
                "n": len(rs),
                "A1_time": float(np.mean([r["A1"]["time"] for r in rs])),
                "A2_time": float(np.mean([r["A2"]["time"] for r in rs])),
                "speedup_gm": gm(sp),
                "speedup_am": float(np.mean(sp)),
                "A1_groups": float(np.mean([r["A1"]["groups"] for r in rs])),
                "A2_groups": float(np.mean([r["A2"]["groups"] for r in rs])),
                "A1_search_s": float(np.mean([r["A1"]["search_s"] for r in rs])),
                "A2_search_s": float(np.mean([r["A2"]["search_s"] for r in rs])),
                "A2_cheap_s": float(np.mean([r["A2"]["virtual_s"] - r["A2"]["groups"] * te for r in rs])),
                "A3_time": float(np.mean([r["A3"]["time"] for r in rs])),
                "A3_groups": float(np.mean([r["A3"]["groups"] for r in rs])),
                "speedup3_gm": gm(sp3),
                "speedup3_am": float(np.mean(sp3)),
            }
    return out, bad


def table(summary, tes, pes):
    ms = [f"{te * 1000:g} ms" for te in tes]
    lines = [
        "| P_E | " + " | ".join(f"T_E={m}: A1 (s) | A2 (s) | speedup A2/A1 GM (AM)" for m in ms) + " |",
        "|---|" + "---|---|---|" * len(tes),
    ]
    for pe in pes:
        cells = []
        for te in tes:
            s = summary.get(f"{pe}/{te}")
            cells += [f"{s['A1_time']:.2f}", f"{s['A2_time']:.2f}", f"{s['speedup_gm']:.2f} ({s['speedup_am']:.2f})"] if s else ["-"] * 3
        lines.append(f"| {pe} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Mean expensive group evaluations, mean algorithm computation time (s), and A3 = Lazy WA* breaking f ties",
        "towards fewer p < 1 edges (as A1 does): its mean time and speedup A3/A1:",
        "",
    ]
    lines += [
        "| P_E | "
        + " | ".join(f"T_E={m}: A1 groups | A2 groups | A1 search s | A2 search s | A3 groups | A3 (s) | A3/A1 GM (AM)" for m in ms)
        + " |",
        "|---|" + "---|---|---|---|---|---|---|" * len(tes),
    ]
    for pe in pes:
        cells = []
        for te in tes:
            s = summary.get(f"{pe}/{te}")
            cells += (
                [
                    f"{s['A1_groups']:.2f}",
                    f"{s['A2_groups']:.2f}",
                    f"{s['A1_search_s']:.3f}",
                    f"{s['A2_search_s']:.3f}",
                    f"{s['A3_groups']:.2f}",
                    f"{s['A3_time']:.2f}",
                    f"{s['speedup3_gm']:.2f} ({s['speedup3_am']:.2f})",
                ]
                if s
                else ["-"] * 7
            )
        lines.append(f"| {pe} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
