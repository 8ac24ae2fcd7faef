"""The RANSAC-Tree as a graph with probabilistic, expensive edges (thesis ch. 7 on ch. 6's tree).

Sec. 7.7 leaves "the integration of ESP* and AEE* into the perception domain, specifically in the
context of RANSAC-Trees" untested; this module is that integration, for ``cfg.edge_search``
"aee" (:func:`~perch_jax.search.aee_star`) and "lazy-wa" (its baseline,
:func:`~perch_jax.search.lazy_weighted_astar` at w = 1).

:class:`ExistenceGraph` reads a :class:`~perch_jax.estimation.ransac_tree.RansacTree` as an
:class:`~perch_jax.search.esp.EdgeProblem`:

- an edge s -> s + (model, batch, i) costs the candidate's **lazy cost**, its C-PERCH cost alone
  against the frame (the depth fitness, known for every candidate without rendering the placed
  objects); "not found" costs ``cfg.null_cost`` and certainly exists; a complete state has a free
  edge to the one goal node;
- it **exists** when, given the objects of s, the candidate is kept as a successor (shown,
  ``max_edge_cost``, the monotone rule unless ``cfg.contact``) and its cost given them is at most
  its lazy cost + ``cfg.existence_slack``: the placed objects neither hide it nor explain its
  points. Checking that is the expensive part: the batch's render given s (memoised by the tree:
  once a batch is scored given s, its other edges cost nothing);
- its **prior** comes from the lazy cost: the share of edges evaluated so far in the same band of
  lazy cost (0.1 wide) that existed, smoothed (+1 / +2); fixed per edge when first asked for.

What a search returns (status "solved"): the path of least total lazy cost among those whose every
edge exists, exactly (h below is consistent). Its cost given the objects before each (the tree's
edge costs, reported as the answer's cost) is within ``K x existence_slack`` above its lazy cost
and may be below it. Nothing is proven about the least cost over the tree (what "mha" bounds).
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter

from perch_jax.estimation.tree import State
from perch_jax.search import Edge, aee_star, lazy_weighted_astar

GOAL = "goal"
BAND = 0.1  # width of a prior's lazy-cost band


class Memory:
    """What the oracle learnt, kept across a run's episodes (the tree's memo keeps the renders):
    ``known`` edge group -> exists, ``tally`` lazy-cost band -> [existed, evaluated], ``priors``
    edge group -> the p first given."""

    def __init__(self):
        self.known, self.tally, self.priors = {}, {}, {}


class ExistenceGraph:
    """:class:`~perch_jax.search.esp.EdgeProblem` over the tree's candidates as they stand.

    ``memory`` (:class:`Memory`: what the oracle answered, the priors given) persists across
    episodes when passed in: a densified tree is searched again without re-asking the oracle.
    """

    def __init__(self, tree, memory: Memory | None = None):
        self.tree, self.cfg = tree, tree.cfg
        self.start, self.goal = State(()), GOAL
        memory = memory or Memory()
        self.known, self.tally, self.priors = memory.known, memory.tally, memory.priors
        self.batches = 0  # (state, model, batch) renders this graph's oracle calls caused
        self.batch_seconds = 0.0
        self.evaluations = 0
        null = self.cfg.null_cost
        self.least = {m: min([null] + [float(cs.fitness.min()) for cs in tree.sets[m] if len(cs.fitness)]) for m in tree.counts}

    def prior(self, group, lazy: float) -> float:
        p = self.priors.get(group)
        if p is None:
            yes, n = self.tally.get(int(lazy / BAND), (0, 0))
            p = self.priors[group] = min(0.99, max(0.01, (yes + 1) / (n + 2)))
        return p

    def out_edges(self, s):
        if s == GOAL:
            return []
        tree = self.tree
        if tree.is_goal(s):
            return [Edge(s, GOAL, 0.0)]
        placed, out = set(s.gids), []
        for model, left in tree.remaining(s).items():
            if left <= 0:
                continue
            for b, cs in enumerate(tree.sets[model]):
                for i, lazy in enumerate(cs.fitness.tolist()):
                    ref = (model, b, i)
                    if ref in placed or lazy > self.cfg.max_edge_cost:
                        continue  # given no objects the cost is the lazy one: above the cap it never exists
                    g = (s.key, ref)
                    out.append(Edge(s, State(s.gids + (ref,)), lazy, self.prior(g, lazy), g))
            out.append(Edge(s, State(s.gids + ((model, -1, -1),)), self.cfg.null_cost))
        return out

    def evaluate(self, e: Edge) -> bool:
        s, ref = e.source, e.target.gids[-1]
        fresh = (s.key, ref[0], ref[1]) not in self.tree.memo
        t0 = time.perf_counter()
        _, cost, keep = self.tree.batch(s, ref[0], ref[1])
        if fresh:
            self.batches += 1
            self.batch_seconds += time.perf_counter() - t0
        ok = bool(keep[ref[2]] and cost[ref[2]] <= e.cost + self.cfg.existence_slack)
        band = self.tally.setdefault(int(e.cost / BAND), [0, 0])
        band[0] += ok
        band[1] += 1
        self.evaluations += 1
        self.known[e.group] = ok
        return ok

    def eval_time(self, e: Edge) -> float:
        """AEE*'s estimate per edge: a batch's render the first time (the mean so far, 20 ms
        before any), next to nothing once it is memoised."""
        if e.p >= 1.0:
            return 0.0
        ref = e.target.gids[-1]
        if (e.source.key, ref[0], ref[1]) in self.tree.memo:
            return 1e-4
        return self.batch_seconds / self.batches if self.batches else 0.02

    def h(self, s) -> float:
        """Per object still to place, its least option (cheapest candidate's lazy cost, or
        null_cost): consistent, as an edge costs at least its object's least option."""
        if s == GOAL:
            return 0.0
        left = self.tree.counts - Counter(r[0] for r in s.gids)
        return float(sum(self.least[m] * n for m, n in left.items()))


def path_gids(edges: list) -> tuple:
    """The placements along a goal path, in its order (each edge adds its target's last one:
    states are multisets, so a node's own order may be another path's)."""
    return tuple(e.target.gids[-1] for e in edges if e.target != GOAL)


@dataclasses.dataclass
class Episode:
    """One search of the tree as it stands, in the terms ransac_tree's loop reads."""

    status: str  # "solved", "no_path", "time_limit", "expansion_limit"
    gids: tuple | None  # the answer's placements in path order (None: none)
    cost: float  # its cost given the objects before each (the tree's edge costs); inf: none
    lazy: float  # its lazy cost
    expanded: int
    evaluations: int  # oracle calls (edges whose existence was asked)
    batches: int  # renders they caused


def search(tree, mode: str, memory: Memory, *, deadline: float | None = None, max_expansions: int | None = None) -> Episode:
    """``mode`` "aee" (ESP* + AEE*, the thesis's time meta-algorithm) or "lazy-wa" (Lazy WA*, w = 1,
    one oracle call per edge) on :class:`ExistenceGraph` of ``tree``."""
    g = ExistenceGraph(tree, memory)
    if mode == "aee":
        r = aee_star(g, g.h, eval_time=g.eval_time, known=dict(memory.known), max_expansions=max_expansions, deadline=deadline)
    else:
        r = lazy_weighted_astar(g, g.h, w=1.0, check_all_edges=False, max_expansions=max_expansions, deadline=deadline)
    gids = path_gids(r.edges) if r.edges else None
    cost = sum(c for _, _, c in tree.edge_terms(gids)) if gids is not None else float("inf")
    lazy = lazy_cost(tree, gids) if gids is not None else float("inf")
    return Episode(r.status, gids, cost, lazy, r.stats.expansions, g.evaluations, g.batches)


def lazy_cost(tree, gids) -> float:
    total = 0.0
    for m, b, i in gids:
        total += tree.cfg.null_cost if i == -1 else float(tree.sets[m][b].fitness[i])
    return total


__all__ = ["Episode", "ExistenceGraph", "GOAL", "Memory", "lazy_cost", "path_gids", "search"]
