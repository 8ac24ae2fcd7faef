"""ESP*, AEE* and Lazy WA* (perch_jax.search.esp) against an independent Dijkstra and brute-force enumeration."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from perch_jax.search.esp import Candidate, Edge, ProbabilisticGraph, aee_policy, aee_star, esp_star, group_of, lazy_weighted_astar

try:
    import networkx as nx
except ImportError:  # pragma: no cover - the dev extra installs it
    nx = None


def reference_cost(problem: ProbabilisticGraph, exists) -> float:
    """Shortest start-goal cost on the realised graph (exists: group key -> bool), by networkx or scipy."""
    edges = [e for es in problem.adj.values() for e in es if e.p >= 1.0 or exists[group_of(e)]]
    if problem.start == problem.goal:
        return 0.0
    if nx is not None:
        G = nx.DiGraph()
        G.add_nodes_from([problem.start, problem.goal])
        for e in edges:
            if not G.has_edge(e.source, e.target) or G[e.source][e.target]["weight"] > e.cost:
                G.add_edge(e.source, e.target, weight=e.cost)
        try:
            return float(nx.shortest_path_length(G, problem.start, problem.goal, weight="weight"))
        except nx.NetworkXNoPath:
            return math.inf
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    nodes = sorted({problem.start, problem.goal} | {e.source for e in edges} | {e.target for e in edges}, key=repr)
    ix = {v: i for i, v in enumerate(nodes)}
    m = coo_matrix(
        ([e.cost for e in edges], ([ix[e.source] for e in edges], [ix[e.target] for e in edges])), shape=(len(nodes),) * 2
    ).tocsr()
    return float(dijkstra(m, indices=ix[problem.start])[ix[problem.goal]])


def grid(rng, n, n_groups, wall=False, radius=1.5):
    """A 4-connected n x n grid, random symmetric costs 1..3, ~12% obstacles, circular edge groups
    (an edge belongs to the lowest circle holding either end); with ``wall``, a wall down the middle
    with two gaps, each its own group, start on the left and goal on the right."""
    free = rng.random((n, n)) >= 0.1
    gaps = []
    if wall:
        free[:, n // 2] = False
        gaps = [int(r) for r in rng.choice(n, 2, replace=False)]
        free[gaps, n // 2] = True
    centres = rng.uniform(0, n - 1, (n_groups, 2))
    prior = {k: float(rng.choice([0.3, 0.6, 0.9])) for k in range(n_groups + len(gaps))}

    def group(a, b):
        for cell in (a, b):
            if wall and cell[1] == n // 2:
                return n_groups + gaps.index(cell[0])
        for k, c in enumerate(centres):
            if min(math.dist(a, c), math.dist(b, c)) <= radius:
                return k
        return None

    cost = {}
    edges = []
    for r, c in itertools.product(range(n), range(n)):
        for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            a, b = (r, c), (r + dr, c + dc)
            if 0 <= b[0] < n and 0 <= b[1] < n and free[a] and free[b]:
                w = cost.setdefault(frozenset((a, b)), float(rng.integers(1, 4)))
                k = group(a, b)
                edges.append(Edge(a, b, w) if k is None else Edge(a, b, w, prior[k], k))
    cells = [tuple(x) for x in np.argwhere(free)]
    left = [x for x in cells if not wall or x[1] < n // 2]
    right = [x for x in cells if not wall or x[1] > n // 2]
    start = left[rng.integers(len(left))]
    goal = right[rng.integers(len(right))]
    exists = {k: bool(rng.random() < p) for k, p in prior.items()}
    return ProbabilisticGraph(edges, start, goal, exists), exists


def manhattan(goal):
    return lambda x: abs(x[0] - goal[0]) + abs(x[1] - goal[1])  # consistent: every edge costs >= 1


def check_path(problem, exists, res):
    """The returned path is a start-goal walk over edges of the realised graph, costing res.cost."""
    assert res.path[0] == problem.start and res.path[-1] == problem.goal
    assert [e.source for e in res.edges] == res.path[:-1] and [e.target for e in res.edges] == res.path[1:]
    assert all(e in problem.adj[e.source] and (e.p >= 1 or exists[group_of(e)]) for e in res.edges)
    assert math.isclose(sum(e.cost for e in res.edges), res.cost)


SOLVERS = {
    "aee-eval-first": lambda P, h: aee_star(P, h, eval_time=0.0),
    "aee-search-first": lambda P, h: aee_star(P, h, eval_time=1e9),
    "aee-paths": lambda P, h: aee_star(P, h, interleave="paths", max_groups=3),
    "aee-time": lambda P, h: aee_star(P, h),
    "lazy-wa*": lambda P, h: lazy_weighted_astar(P, h),
    "lazy-wa*-groups": lambda P, h: lazy_weighted_astar(P, h, check_all_edges=False),
    "lazy-wa*-certain-ties": lambda P, h: lazy_weighted_astar(P, h, prefer_certain=True),
}


def test_shortest_path_on_the_realised_graph_or_failure():
    """(a) ESP*+AEE* (every interleaving) and Lazy WA* (w=1) find the realised graph's shortest
    path cost, and fail exactly when it has no start-goal path."""
    outcomes = {"reachable": 0, "unreachable": 0}
    for seed in range(24):
        rng = np.random.default_rng(seed)
        P, exists = grid(rng, n=8 + seed % 5, n_groups=2 + seed % 4, wall=seed % 2 == 1)
        ref = reference_cost(P, exists)
        outcomes["reachable" if ref < math.inf else "unreachable"] += 1
        for h in (None, manhattan(P.goal)):
            for name, solve in SOLVERS.items():
                P.calls.clear()
                res = solve(P, h)
                assert res.found == (ref < math.inf), (seed, name, res.status, ref)
                if res.found:
                    assert math.isclose(res.cost, ref), (seed, name, res.cost, ref)
                    check_path(P, exists, res)
                else:
                    assert res.status == "no_path" and res.cost == math.inf and res.path == []
                assert res.stats.evaluations == len(P.calls)
                assert res.stats.group_evaluations == len({group_of(e) for e in P.calls if e.p < 1})
                if name.startswith("aee"):  # one oracle call per group, never on a certain edge
                    assert all(e.p < 1 for e in P.calls) and res.stats.evaluations == res.stats.group_evaluations
    assert outcomes["reachable"] >= 5 and outcomes["unreachable"] >= 2, outcomes


def tiny_instances():
    for seed in range(8):  # small grids with a few circular groups
        rng = np.random.default_rng(100 + seed)
        P, _ = grid(rng, n=5, n_groups=3 + seed % 2, wall=seed % 3 == 0, radius=1.0)
        yield f"grid{seed}", P, manhattan(P.goal) if seed % 2 else None
    for seed in range(6):  # random digraphs, ungrouped stochastic edges (each its own group)
        rng = np.random.default_rng(200 + seed)
        n = 7
        pairs = [(u, v) for u in range(n) for v in range(n) if u != v and rng.random() < 0.45]
        stoch = set(rng.choice(len(pairs), min(6, len(pairs)), replace=False).tolist())
        edges = [
            Edge(u, v, float(rng.integers(1, 6)), float(rng.choice([0.3, 0.6, 0.9])) if i in stoch else 1.0)
            for i, (u, v) in enumerate(pairs)
        ]
        yield f"digraph{seed}", ProbabilisticGraph(edges, 0, n - 1), None


@pytest.mark.parametrize("name,P,h", list(tiny_instances()), ids=lambda x: x if isinstance(x, str) else "")
def test_esp_expected_cost_matches_enumeration(name, P, h):
    """(b) ESP*'s stated quantities against all 2^k group realisations: Eq. 7.1's E[c*(G)] (inf when
    P(no path) > 0), P(no path), E[c*(G) | a path], the law of c*(G) from the paths' p_shortest,
    and Thm. 4 itself: in every realisation the cheapest existing member of S_sigma is a shortest path."""
    prior = P.groups()
    keys = sorted(prior, key=repr)
    assert 1 <= len(keys) <= 8
    res = esp_star(P, h)
    assert res.status == "complete"
    costs = [q.cost for q in res.paths]
    assert costs == sorted(costs)
    law: dict = {}
    p_none = total = 0.0
    for bits in itertools.product((False, True), repeat=len(keys)):
        exists = dict(zip(keys, bits))
        pg = math.prod(prior[k] if b else 1 - prior[k] for k, b in exists.items())
        c = reference_cost(P, exists)
        live = [q.cost for q in res.paths if all(exists[g] for g in q.groups)]
        assert min(live, default=math.inf) == c, (name, exists, c, live)
        if c == math.inf:
            p_none += pg
        else:
            total += pg * c
            law[c] = law.get(c, 0.0) + pg
    assert math.isclose(res.p_unreachable, p_none, abs_tol=1e-12)
    if p_none > 1e-15:
        assert res.expected_cost == math.inf
    else:
        assert math.isclose(res.expected_cost, total, rel_tol=1e-9)
    if law:
        assert math.isclose(res.expected_cost_if_reachable, total / (1 - p_none), rel_tol=1e-9)
    else:
        assert not res.paths and math.isnan(res.expected_cost_if_reachable)
    got: dict = {}
    for q in res.paths:
        got[q.cost] = got.get(q.cost, 0.0) + q.p_shortest
        assert math.isclose(q.p_exists, math.prod(prior[g] for g in q.groups))
        assert q.path[0] == P.start and q.path[-1] == P.goal and math.isclose(sum(e.cost for e in q.edges), q.cost)
        assert q.groups == {group_of(e) for e in q.edges if e.p < 1}
    for c in set(law) | set(got):
        assert math.isclose(got.get(c, 0.0), law.get(c, 0.0), abs_tol=1e-12), (name, c)
    if res.paths:
        assert res.cost == max(res.paths, key=lambda q: (q.p_shortest, -q.cost)).cost


def test_esp_known_groups_condition_the_expectation():
    P, _ = grid(np.random.default_rng(7), n=5, n_groups=3, radius=1.0)
    prior = P.groups()
    fixed = sorted(prior, key=repr)[0]
    for value in (False, True):
        res = esp_star(P, known={fixed: value})
        rest = [k for k in sorted(prior, key=repr) if k != fixed]
        total = p_none = 0.0
        for bits in itertools.product((False, True), repeat=len(rest)):
            exists = {fixed: value, **dict(zip(rest, bits))}
            pg = math.prod(prior[k] if exists[k] else 1 - prior[k] for k in rest)
            c = reference_cost(P, exists)
            p_none += pg * (c == math.inf)
            total += pg * (c if c < math.inf else 0.0)
        assert math.isclose(res.p_unreachable, p_none, abs_tol=1e-12)
        assert all(fixed not in q.groups for q in res.paths)
        if p_none < 1:
            assert math.isclose(res.expected_cost_if_reachable, total / (1 - p_none), rel_tol=1e-9)


def star(paths, realised):
    """start -> one middle chain per path -> goal; ``paths``: (total cost, [(group, p) per uncertain edge])."""
    edges = []
    for i, (cost, groups) in enumerate(paths):
        chain = ["s"] + [f"p{i}n{j}" for j in range(max(1, len(groups)))] + ["g"]
        legs = len(chain) - 1
        for j in range(legs):
            gp = groups[j] if j < len(groups) else None
            edges.append(Edge(chain[j], chain[j + 1], cost / legs, gp[1] if gp else 1.0, gp[0] if gp else None))
    return ProbabilisticGraph(edges, "s", "g", realised)


@pytest.mark.parametrize("interleave", ["paths", "time"])
def test_aee_evaluates_only_the_deciding_group(interleave):
    """(c) The cheapest path has one uncertain edge and it exists: one expensive evaluation settles it."""
    P = star([(10.0, [("a", 0.9)]), (12.0, [("b", 0.9)]), (15.0, [])], {"a": True, "b": True})
    res = aee_star(P, interleave=interleave, eval_time=1e9)
    assert res.found and res.cost == 10.0
    assert res.stats.group_evaluations == 1 and [group_of(e) for e in P.calls] == ["a"]


def test_aee_fails_first_where_lazy_wastar_does_not():
    """The cheapest path crosses a likely group x, then an unlikely one a that is absent. AEE*, seeing
    the whole path, evaluates a alone; Lazy WA* meets x first and evaluates both."""
    P = star([(10.0, [("x", 0.9), ("a", 0.2)]), (11.0, [])], {"x": True, "a": False})
    res = aee_star(P, interleave="paths")
    assert res.found and res.cost == 11.0 and [group_of(e) for e in P.calls] == ["a"]
    P.calls.clear()
    lazy = lazy_weighted_astar(P, check_all_edges=False)
    assert lazy.found and lazy.cost == 11.0 and lazy.stats.group_evaluations == 2


def test_aee_policy_on_one_path_is_the_fail_first_order():
    """One uncertain path against a certain, costlier one: B = 2 until it is settled, so the expected
    area is 2 sum_i t_i prod_{j<i} p_j; the policy's value is the best of all 3! orders."""
    p = {"g1": 0.5, "g2": 0.1, "g3": 0.9}
    t = {"g1": 1.0, "g2": 3.0, "g3": 0.5}
    cands = [Candidate(10.0, frozenset(p)), Candidate(20.0, frozenset())]
    choice = aee_policy(cands, p, t)

    def area(order):
        return 2 * sum(t[g] * math.prod(p[q] for q in order[:i]) for i, g in enumerate(order))

    best = min(itertools.permutations(p), key=area)
    assert math.isclose(choice.expected_area, area(best)) and choice.group == best[0]
    assert aee_policy(cands, p, t, status={"g1": False}).group is None  # refuted: nothing to do


def test_aee_star_too_many_groups_falls_back_to_fail_first():
    """With more groups on the cheapest path than max_groups, AEE* orders them by t / (1 - p)
    (equal t here: least likely first); the unlikely group is absent, so it is the only evaluation."""
    groups = [("g0", 0.9), ("g1", 0.7), ("g2", 0.2), ("g3", 0.8)]
    P = star([(10.0, groups), (11.0, [])], {"g0": True, "g1": True, "g2": False, "g3": True})
    res = aee_star(P, interleave="paths", max_groups=2)
    assert res.found and res.cost == 11.0 and [group_of(e) for e in P.calls] == ["g2"]


def test_a_deadline_stops_both_with_what_is_verified():
    """Past the deadline: status "time_limit"; AEE* keeps the goal path it has verified (none yet
    here, at the first step), Lazy WA* returns none; a far deadline changes nothing."""
    rng = np.random.default_rng(3)
    P, exists = grid(rng, n=8, n_groups=3)
    ref = reference_cost(P, exists)
    ticks = itertools.count()
    clock = lambda: float(next(ticks))  # noqa: E731  (one tick per look at the clock)
    for solve in (aee_star, lazy_weighted_astar):
        res = solve(P, manhattan(P.goal), deadline=0.5, clock=clock)
        assert res.status == "time_limit" and res.path == [] and res.cost == math.inf
        far = solve(P, manhattan(P.goal), deadline=math.inf)
        assert far.found == (ref < math.inf) and (not far.found or math.isclose(far.cost, ref))
