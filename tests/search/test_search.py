"""Search guarantees on random graphs and trees, against networkx shortest paths and exhaustive search."""

from __future__ import annotations

import math
import zlib

import networkx as nx
import numpy as np
import pytest

from perch_jax.search import INF, Limits, Successors, astar, improved_mha_star, mha_star


class GraphProblem:
    """A random weighted digraph; optionally lazy: successors report cost * lazy_factor <= cost."""

    def __init__(self, G: nx.DiGraph, start, goals, lazy_factor=None):
        self.G, self.start, self.goals, self.lazy_factor = G, start, set(goals), lazy_factor
        self.evaluations = 0

    def is_goal(self, s):
        return s in self.goals

    def successors(self, s):
        nb = list(self.G.successors(s))
        c = [self.G[s][t]["weight"] for t in nb]
        if self.lazy_factor is None:
            return Successors(nb, c)
        return Successors(nb, [x * self.lazy_factor for x in c], True)

    def evaluate(self, parent, child):
        self.evaluations += 1
        return self.G[parent][child]["weight"]


def random_graph(rng, n=60, p=0.08, tree=False):
    if tree:
        G = nx.DiGraph()
        for v in range(1, n):
            G.add_edge(int(rng.integers(0, v)), v, weight=float(rng.uniform(0.1, 5)))
    else:
        G = nx.gnp_random_graph(n, p, seed=int(rng.integers(1 << 30)), directed=True)
        for u, v in G.edges:
            G[u][v]["weight"] = float(rng.uniform(0.1, 5))
    # a consistent heuristic: exact distance to the goal set, scaled down
    return G


def goal_distance(G, goals):
    R = G.reverse()
    d = {}
    for g in goals:
        for v, x in nx.single_source_dijkstra_path_length(R, g).items():
            d[v] = min(d.get(v, INF), x)
    return d


def optimum(G, start, goals):
    d = nx.single_source_dijkstra_path_length(G, start)
    return min((d[g] for g in goals if g in d), default=INF)


def heuristics(G, goals, rng):
    exact = goal_distance(G, goals)
    h0 = lambda s: 0.5 * exact.get(s, 0.0)  # consistent: a fraction of the true distance
    noise = {v: rng.uniform(0, 10) for v in G.nodes}
    hs = [lambda s: exact.get(s, 50.0) * 3.0, lambda s: noise[s]]  # inadmissible / uncalibrated
    return h0, hs


def path_cost(G, path):
    return sum(G[a][b]["weight"] for a, b in zip(path, path[1:]))


ALGOS = {
    "astar": lambda P, h0, hs, w: astar(P, h0, w=1.0),
    "wastar": lambda P, h0, hs, w: astar(P, h0, w=w),
    "mha": lambda P, h0, hs, w: mha_star(P, h0, hs, w1=math.sqrt(w), w2=math.sqrt(w)),
    "mha++": lambda P, h0, hs, w: improved_mha_star(P, h0, hs, w=w, variant="plus"),
    "focal": lambda P, h0, hs, w: improved_mha_star(P, h0, hs, w=w, variant="focal"),
    "unconstrained": lambda P, h0, hs, w: improved_mha_star(P, h0, hs, w=w, variant="unconstrained"),
    "focal-calibrated": lambda P, h0, hs, w: improved_mha_star(P, h0, hs, w=w, variant="focal", rank="calibrated"),
}


@pytest.mark.parametrize("algo", list(ALGOS))
@pytest.mark.parametrize("lazy", [False, True])
def test_bounded_suboptimality_on_random_graphs_and_trees(algo, lazy):
    rng = np.random.default_rng(zlib.crc32(f"{algo}-{lazy}".encode()))
    for trial in range(40):
        tree = trial % 2 == 1
        G = random_graph(rng, n=int(rng.integers(20, 80)), tree=tree)
        start = 0
        goals = [int(x) for x in rng.choice(list(G.nodes), size=int(rng.integers(1, 4)), replace=False) if x != 0] or [1]
        opt = optimum(G, start, goals)
        h0, hs = heuristics(G, goals, rng)
        w = float(rng.choice([1.0, 1.5, 3.0, 10.0]))
        P = GraphProblem(G, start, goals, lazy_factor=0.5 if lazy else None)
        res = ALGOS[algo](P, h0, hs, w)
        if opt == INF:
            assert res.status == "no_solution" and res.cost == INF, (algo, trial)
            continue
        assert res.solved, (algo, trial, res.status)
        bound = 1.0 if algo == "astar" else w
        assert res.cost <= bound * opt + 1e-9, (algo, trial, res.cost, opt, w)
        assert res.path[0] == start and res.path[-1] in goals
        assert res.cost == pytest.approx(path_cost(G, res.path))  # the reported cost is the true one
        # Theorems 8 and 10: MHA variants expand a state at most twice; WA* (w > 1) at most once.
        # (Optimal A* with lazy, under-estimated edges may legitimately re-expand.)
        if algo not in ("astar", "wastar"):
            assert res.stats.max_expansions_of_a_state <= 2, (algo, trial)
        elif algo == "wastar" and w > 1:
            assert res.stats.max_expansions_of_a_state <= 1, (algo, trial)
        assert res.bound <= bound + 1e-12 and res.lower_bound <= opt + 1e-9
        if lazy:
            assert P.evaluations == res.stats.evaluated <= G.number_of_edges()


def test_lazy_evaluation_saves_true_evaluations():
    """With an informative heuristic, lazy A* evaluates only the edges it is about to expand."""
    rng = np.random.default_rng(0)
    G = nx.DiGraph()
    frontier, nxt = [0], 1
    for _depth in range(5):  # branching 8, depth 5
        new = []
        for u in frontier[:40]:
            for _ in range(8):
                G.add_edge(u, nxt, weight=float(rng.uniform(1, 2)))
                new.append(nxt)
                nxt += 1
        frontier = new
    goals = [frontier[17]]
    exact = goal_distance(G, goals)
    h = lambda s: 0.95 * exact.get(s, 100.0)
    P = GraphProblem(G, 0, goals, lazy_factor=0.9)
    res = astar(P, h)
    assert res.solved and res.cost == pytest.approx(optimum(G, 0, goals))
    assert res.stats.evaluated < res.stats.generated / 4, (res.stats.evaluated, res.stats.generated)


def test_exhaustive_search_agrees_on_small_trees():
    """On small trees every algorithm with w = 1 returns the cost found by enumerating all leaves."""
    rng = np.random.default_rng(7)
    for _ in range(30):
        G = random_graph(rng, n=15, tree=True)
        leaves = [v for v in G.nodes if G.out_degree(v) == 0]
        goals = [int(x) for x in rng.choice(leaves, size=min(3, len(leaves)), replace=False)]
        best = min(nx.shortest_path_length(G, 0, g, weight="weight") for g in goals)
        h0, hs = heuristics(G, goals, rng)
        for name in ("astar", "focal", "mha++"):
            res = ALGOS[name](GraphProblem(G, 0, goals), h0, hs, 1.0)
            assert res.cost == pytest.approx(best), name


def test_no_solution_and_limits():
    G = nx.DiGraph()
    G.add_weighted_edges_from([(0, 1, 1.0), (1, 2, 1.0), (3, 4, 1.0)])
    for name, algo in ALGOS.items():
        res = algo(GraphProblem(G, 0, [4]), None, [lambda s: 0.0], 2.0)
        assert res.status == "no_solution" and res.path == [] and res.cost == INF, name
    # a long chain with an expansion limit returns the limit status and no goal
    C = nx.DiGraph()
    C.add_weighted_edges_from([(i, i + 1, 1.0) for i in range(100)])
    res = astar(GraphProblem(C, 0, [100]), None, limits=Limits(expansions=10))
    assert res.status == "expansion_limit" and res.stats.expanded == 10 and res.cost == INF
    # the MHA variants hold an expansion limit per expansion, though a round of theirs expands
    # up to 1 + len(hs) states
    rng = np.random.default_rng(3)
    G = random_graph(rng, n=80)
    h0, hs = heuristics(G, [79], rng)
    for k in range(1, 13):
        lim = Limits(expansions=k)
        runs = {"mha": mha_star(GraphProblem(G, 0, [79]), h0, hs, w1=1.5, w2=1.5, limits=lim)}
        for variant in ("plus", "focal", "unconstrained"):
            runs[variant] = improved_mha_star(GraphProblem(G, 0, [79]), h0, hs, w=2.0, variant=variant, limits=lim)
        for name, r in runs.items():
            assert r.stats.expanded <= k, (name, k, r.stats.expanded, r.status)


def test_anytime_incumbents_and_deterministic_ties():
    # Two goals, the first found is worse; the callback sees both, in order of improvement.
    G = nx.DiGraph()
    G.add_weighted_edges_from([(0, 1, 1.0), (1, 2, 1.0), (0, 3, 0.5), (3, 4, 0.5), (4, 5, 0.5), (5, 6, 0.4)])
    seen = []
    res = improved_mha_star(
        GraphProblem(G, 0, [2, 6]),
        None,
        [lambda s: {0: 1, 1: 0, 2: 0}.get(s, 5)],
        w=10.0,
        variant="unconstrained",
        callback=lambda c, p: seen.append(c),
    )
    assert res.solved and seen == sorted(seen, reverse=True) and res.cost == seen[-1]
    # ties are broken the same way every run
    rng = np.random.default_rng(3)
    G = random_graph(rng, 50)
    for e in G.edges:
        G.edges[e]["weight"] = 1.0
    a = astar(GraphProblem(G, 0, [49]), None).path
    b = astar(GraphProblem(G, 0, [49]), None).path
    assert a == b


def test_focal_uses_the_inadmissible_guidance():
    """A chain guided by a perfect inadmissible heuristic needs few expansions; pure A* needs many."""
    G = nx.DiGraph()
    n = 200
    for i in range(n):
        G.add_edge(i, i + 1, weight=1.0)
        G.add_edge(i, 1000 + i, weight=0.9)  # dead-end detours, cheaper per step
        G.add_edge(1000 + i, 2000 + i, weight=0.9)
    P = GraphProblem(G, 0, [n])
    plain = astar(P, None)
    guided = improved_mha_star(GraphProblem(G, 0, [n]), None, [lambda s: (n - s) if s <= n else 10**6], w=3.0, variant="focal")
    assert guided.cost <= 3.0 * plain.cost
    # Half of Focal-MHA*'s expansions are the anchor's, and it stops once 3 * f_min reaches the
    # goal's cost: about 2/3 of A*'s expansions here (A* must also expand every cheap detour).
    assert guided.stats.expanded < 0.75 * plain.stats.expanded


# --- sliding tiles (the Fig. 8.5 benchmark's domain) ---


def _tiles_reference(s, target, n):
    """Manhattan distance plus linear conflicts, written plainly: per line, two moves for every tile
    outside the longest run already in target order (found by trying every subset)."""
    import itertools as it

    pos = {t: divmod(i, n) for i, t in enumerate(target)}
    d, rows, cols = 0, [[] for _ in range(n)], [[] for _ in range(n)]
    for i, t in enumerate(s):
        if t:
            r, c = divmod(i, n)
            d += abs(r - pos[t][0]) + abs(c - pos[t][1])
            if r == pos[t][0]:
                rows[r].append(pos[t][1])
            if c == pos[t][1]:
                cols[c].append(pos[t][0])
    for line in rows + cols:
        keep = max(k for k in range(len(line) + 1) for sub in it.combinations(line, k) if list(sub) == sorted(set(sub)))
        d += 2 * (len(line) - keep)
    return d


def _bfs_from_goal(n=3, depth=16):
    from collections import deque

    from benchmarks.tiles import SlidingTiles, goal_of

    P = SlidingTiles(goal_of(n), n)
    dist, q = {P.goal: 0}, deque([P.goal])
    while q:
        s = q.popleft()
        if dist[s] == depth:
            continue
        for c in P.successors(s).states:
            if c not in dist:
                dist[c] = dist[s] + 1
                q.append(c)
    return dist


def test_tile_distance_matches_a_plain_reference():
    from benchmarks.tiles import TileDistance, goal_of, random_walk

    for n in (3, 4, 6):
        rng = np.random.default_rng(n)
        targets = [goal_of(n)] + [random_walk(goal_of(n), int(rng.integers(5, 200)), n, rng) for _ in range(4)]
        D = TileDistance(targets, n)
        for _ in range(150):
            s = random_walk(goal_of(n), int(rng.integers(0, 400)), n, rng)
            assert list(D(s)) == [_tiles_reference(s, t, n) for t in targets]


def test_tile_heuristic_is_admissible_and_consistent_against_bfs():
    from benchmarks.tiles import SlidingTiles, goal_of

    dist = _bfs_from_goal(3, depth=16)
    P = SlidingTiles(goal_of(3), 3)
    states = list(dist)[:: max(1, len(dist) // 4000)]
    for s in states:
        assert P.h(s) <= dist[s]  # admissible: BFS gives the true distance
        for c in P.successors(s).states:
            assert abs(P.h(s) - P.h(c)) <= 1  # consistent with unit moves


def test_tile_database_heuristics_keep_the_bound():
    """MHA* and Improved MHA* with the database heuristics and shortcut edges: every returned path is
    a real move sequence (shortcuts only from stored configurations, at their stored cost) and
    costs <= w * the BFS distance (shortcuts are real paths, so they cannot beat BFS)."""
    from benchmarks.tiles import SlidingTiles, database_heuristics, goal_of, random_walk

    dist = _bfs_from_goal(3, depth=20)
    rng = np.random.default_rng(7)
    for k in range(6):
        start = random_walk(goal_of(3), 30 + k, 3, rng)
        if start not in dist:
            continue
        h0, hs, Q = database_heuristics(SlidingTiles(start, 3), np.random.default_rng(k), w=3.0, size=200)
        for r in (
            improved_mha_star(Q, h0, hs, w=3.0, variant="plus", rank="additive"),
            improved_mha_star(Q, h0, hs, w=3.0, variant="focal"),
            mha_star(Q, h0, hs, w1=1.5, w2=2.0),
        ):
            assert r.solved and r.path[0] == start and r.path[-1] == Q.goal
            cost = 0.0
            for a, b in zip(r.path, r.path[1:]):
                if b in SlidingTiles(a, 3).successors(a).states:  # one move of the blank
                    cost += 1
                else:
                    assert b == Q.goal and a in Q.shortcuts and Q.shortcuts[a] >= dist.get(a, 0)
                    cost += Q.shortcuts[a]
            assert cost == r.cost
            assert r.cost <= 3.0 * dist[start] + 1e-9
