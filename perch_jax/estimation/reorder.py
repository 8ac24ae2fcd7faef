"""Re-ordering moves: a local search over the tree's own paths from a complete scene (anytime).

A first answer can hold an object at the wrong place of the order. On YCB-V 2 the first
answer places the sugar box last, 0.14 d off, at an edge cost of 0.641; the scene that places
it third, before the pitcher, right, costs 0.44 less in all, and the search found it only in its
w = 5.5 run, after 137 expansions (BENCHMARKS.md "Re-ordering moves"). A move takes one object
out of the scene's order and puts it back at another place: at its current candidate, at "not
found", or at one of its model's cheapest candidates given the objects before it.

Every path priced here is one of the tree's: each edge a successor the tree generates from that
prefix (with its collision, visibility, occlusion and edge-cost pruning: :meth:`SceneTree.kept`),
at the tree's cost (the lazy edge evaluated, memoised with the search's own evaluations). So a
cheaper scene found here is a goal of the same tree, and the bound a later search proves, over
the tree as it saw it, covers it. Edges from prefixes the search never expanded are scored one candidate at a
time (``SceneTree.single``) rather than by expanding the prefix. Edge costs are never negative,
so a path is dropped as soon as its partial sum reaches the incumbent's cost. Moves repeat from
each cheaper scene (first improvement, the dearest objects tried first) until none lowers the
cost or the deadline passes; without a deadline the result depends on nothing but the inputs.
"""

from __future__ import annotations

import math
import time

import numpy as np

from perch_jax.estimation import solids
from perch_jax.estimation.tree import SceneTree, State


def _scored(tree: SceneTree, s: State, gid: int) -> tuple[dict, np.ndarray | None, np.ndarray]:
    """(counts (1,) per term, residual (1,) or None, colliding (1,)) of candidate gid added to s:
    from s's expansion if one was scored against s's placements at this alpha's refinements, else
    scored alone (memoised per alpha in ``tree.single``)."""
    name, i = tree.gid_of[gid]
    key = (s.key, gid)
    b = tree.batches.get(s.key)
    if key not in tree.single and b is not None and b.placements == tuple(tree.placements(s)):
        rr = b.residual[name]
        return {k: v[i : i + 1] for k, v in b.counts[name].items()}, None if rr is None else rr[i : i + 1], b.colliding[name][i : i + 1]
    if key not in tree.single:
        c, cfg, parent = tree.cand[name], tree.cfg, tree.placements(s)
        residual = len(s) == tree.K - 1 and not cfg.clutter_mode
        coll = solids.colliding(tree.solid[name], c["camera"][i : i + 1], [tree.solid_of(q) for q in parent], cfg.collision_tolerance)
        res = tree.scorer.score_candidates(c["cid"], parent, [i], clutter=cfg.clutter_mode, residual=residual)
        tree.hypotheses_scored += 1
        t = {k: int(v[0]) for k, v in res.counts.items()} | ({"residual": int(res.residual[0])} if residual else {})
        tree.single[key] = (t, bool(coll[0]))
    t, coll = tree.single[key]
    rr = np.array([t["residual"]]) if "residual" in t else None
    return {k: np.array([v]) for k, v in t.items() if k != "residual"}, rr, np.array([coll])


def _null(tree: SceneTree, s: State, name: str) -> float:
    """The cost of "not found" for model ``name`` added to s (as :meth:`SceneTree.successors` gives it)."""
    key = (s.key, name)
    if key not in tree.null_cost:
        res = None
        if len(s) == tree.K - 1 and not tree.cfg.clutter_mode:  # last: it leaves the parent's residual set unexplained
            res = tree.scorer.score_candidates(tree.cand[name]["cid"], tree.placements(s), [0], clutter=False, residual=True)
        tree.null_cost[key] = tree.null_edge(res)
    return tree.null_cost[key]


def grid_cost(tree: SceneTree, s: State, gid: int) -> float:
    """The grid-pose cost of the tree's edge adding gid to s; inf where the tree prunes it."""
    name, i = tree.gid_of[gid]
    if i < 0:
        return _null(tree, s, name)
    k, rr, coll = _scored(tree, s, gid)
    cost = tree.edge_costs(k, rr)
    return float(cost[0]) if tree.kept(k, cost, rr, coll)[0] else math.inf


def edge(tree: SceneTree, s: State, gid: int) -> float:
    """The tree's cost of the edge adding gid to s: its lazy edge evaluated (as the search would
    evaluate it, memoised), inf where the tree prunes it."""
    c = grid_cost(tree, s, gid)
    if math.isinf(c) or tree.gid_of[gid][1] < 0 or not tree.cfg.icp:
        return c
    return tree.evaluate(s, State(s.gids + (gid,)))


def edges_of(tree: SceneTree, gids) -> list[float]:
    """The costs of the tree's edges along the path adding gids in order from the root (:func:`edge`)."""
    return [edge(tree, State(tuple(gids[:k])), g) for k, g in enumerate(gids)]


def path_cost(tree: SceneTree, gids) -> float:
    """The cost of the tree's path adding gids in order from the root (inf if it leaves the tree)."""
    return sum(edges_of(tree, gids))


def _choices(tree: SceneTree, prefix: State, gid: int, tries: int, pool: int) -> list[int]:
    """The gids a move tries for gid's object after ``prefix``: its own, "not found", and the
    ``tries`` cheapest kept candidates of its model given the prefix. They are read from the
    prefix's expansion; where the search never expanded it, the ``pool`` cheapest of the nearest
    expanded prefix are scored given the prefix and the cheapest taken."""
    name, _ = tree.gid_of[gid]
    anc = prefix
    while anc.key not in tree.batches:
        anc = State(anc.gids[:-1])
    b, c = tree.batches[anc.key], tree.cand[name]
    cost = tree.edge_costs(b.counts[name], b.residual[name])
    idx = np.flatnonzero(tree.kept(b.counts[name], cost, b.residual[name], b.colliding[name]))
    top = [c["base"] + int(i) for i in idx[np.argsort(cost[idx], kind="stable")][: tries if anc is prefix else pool]]
    if anc is not prefix:
        top = sorted(top, key=lambda g: grid_cost(tree, prefix, g))[:tries]
    return list(dict.fromkeys([gid, tree.null_gid[name], *top]))


def improve(tree: SceneTree, gids, deadline: float | None = None, tries: int = 3, pool: int = 8) -> tuple[tuple, float, dict]:
    """Re-ordering moves from the complete scene ``gids`` (see the module docstring), at the tree's
    current alpha, until no move lowers its cost or ``deadline`` (time.perf_counter()) passes.

    Returns (gids, cost, stats): the cheapest path found (``gids`` itself if none is cheaper),
    its cost, and {"moves" (cheaper scenes taken), "paths" (priced), "seconds", "complete" (no
    move of the last scene is cheaper: False when the deadline cut it short)}.
    """
    t0 = time.perf_counter()
    gids = tuple(gids)
    if tree.start.key not in tree.batches:  # the candidates of the first place come from the root's expansion
        tree.successors(tree.start)
    edges = edges_of(tree, gids)
    best, moves, paths = sum(edges), 0, 0

    def late():
        return deadline is not None and time.perf_counter() >= deadline

    while not late():
        found = None
        for j in sorted(range(len(gids)), key=lambda j: -edges[j]):
            rest, pre = gids[:j] + gids[j + 1 :], 0.0
            for p in range(len(rest) + 1):
                if p:
                    pre += edges[p - 1] if p <= j else edge(tree, State(rest[: p - 1]), rest[p - 1])
                if pre >= best or late():  # the edges that follow only add
                    break
                for g in _choices(tree, State(rest[:p]), gids[j], tries, pool):
                    seq = rest[:p] + (g,) + rest[p:]
                    if seq == gids:
                        continue
                    paths += 1
                    s, total = State(rest[:p]), pre
                    for g2 in seq[p:]:
                        total += edge(tree, s, g2)
                        if total >= best - 1e-9:
                            break
                        s = State(s.gids + (g2,))
                    else:
                        found = seq, total
                        break
                if found or late():
                    break
            if found or late():
                break
        if found is None:
            return gids, best, {"moves": moves, "paths": paths, "seconds": round(time.perf_counter() - t0, 3), "complete": not late()}
        gids, best, moves = found[0], found[1], moves + 1
        edges = edges_of(tree, gids)
        best = sum(edges)  # the same sum, in the order of the new path's edges
    return gids, best, {"moves": moves, "paths": paths, "seconds": round(time.perf_counter() - t0, 3), "complete": False}
