"""Search on graphs with probabilistic, expensive-to-evaluate edges (thesis ch. 7; Narayanan & Likhachev, ICAPS 2017).

Problem interface (:class:`EdgeProblem`): ``start`` and ``goal`` nodes (hashable), ``out_edges(x)``
giving :class:`Edge` records and an oracle ``evaluate(edge) -> bool`` (the edge exists or not; what
a call costs is the caller's business: the algorithms count calls and time them, and ``aee_star``
takes an estimate ``eval_time``). An :class:`Edge` has a fixed cost, an existence prior ``p``
(``1.0``: known to exist) and an optional ``group``. The unit of uncertainty is the *group*: the
edges of a group exist or not together, its prior is the common ``p`` of its edges (a mismatch is an
error), distinct groups are independent Bernoulli variables, and evaluating any edge of a group
reveals the whole group. An ungrouped edge with ``p < 1`` is its own group (directed: give both
directions of an undirected edge one group). :class:`ProbabilisticGraph` is a ready-made problem.

* :func:`esp_star` -- Expected Shortest Paths* (Alg. 6): A* on the graph augmented with the set of
  uncertain groups a path traverses, with the thesis's dominance pruning; returns S_sigma and the
  expected shortest-path cost (Eq. 7.1). No oracle calls.
* :func:`aee_policy` -- Anytime Edge Evaluation* (Sec. 7.5): the next group to evaluate for a set
  of candidate paths, by solving the stochastic shortest path problem of Eq. 7.3 exactly.
* :func:`aee_star` -- the interleaved ESP* + AEE* of Sec. 7.6 (meta-algorithm: run whichever of
  search / evaluation has used less time; candidate paths = the cheapest OPEN state per distinct
  set of uncertain groups, plus the goal paths found); ends with the true shortest path.
* :func:`lazy_weighted_astar` -- the baseline, Lazy WA* (Cohen, Phillips & Likhachev 2014).

May import: nothing of perception.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
import time
from collections import defaultdict
from collections.abc import Callable, Hashable, Iterable, Mapping, Sequence
from typing import NamedTuple, Protocol

INF = math.inf


class Edge(NamedTuple):
    """A possible edge: ``cost`` if it exists; it exists with prior ``p`` (1.0: certainly)."""

    source: Hashable
    target: Hashable
    cost: float
    p: float = 1.0
    group: Hashable | None = None


@dataclasses.dataclass(frozen=True)
class _OwnGroup:
    """The group of an ungrouped stochastic edge (its own; a dataclass so it equals no user tuple)."""

    source: Hashable
    target: Hashable


def group_of(edge: Edge) -> Hashable:
    """The key of the group that decides whether ``edge`` exists."""
    return edge.group if edge.group is not None else _OwnGroup(edge.source, edge.target)


class EdgeProblem(Protocol):
    start: Hashable
    goal: Hashable

    def out_edges(self, x) -> Iterable[Edge]: ...

    def evaluate(self, edge: Edge) -> bool: ...


class ProbabilisticGraph:
    """An :class:`EdgeProblem` from a list of edges; ``realised`` (group key -> bool, or a callable
    edge -> bool) answers ``evaluate``; every call is logged in ``self.calls``."""

    def __init__(self, edges: Iterable[Edge], start, goal, realised: Mapping | Callable | None = None):
        self.start, self.goal, self.realised = start, goal, realised
        self.adj: dict = defaultdict(list)
        for e in edges:
            self.adj[e.source].append(e)
        self.calls: list[Edge] = []

    def out_edges(self, x):
        return self.adj.get(x, ())

    def evaluate(self, edge: Edge) -> bool:
        self.calls.append(edge)
        if edge.p >= 1.0:
            return True
        if callable(self.realised):
            return bool(self.realised(edge))
        return bool(self.realised[group_of(edge)])

    def groups(self) -> dict:
        """Group key -> prior, for the uncertain groups."""
        return {group_of(e): e.p for es in self.adj.values() for e in es if e.p < 1.0}


@dataclasses.dataclass
class EdgeStats:
    expansions: int = 0  # states closed (ESP*: augmented states)
    generated: int = 0
    pruned: int = 0  # ESP*: successors dropped by dominance / by a goal path (Alg. 6 l. 25-27, 50)
    evaluations: int = 0  # oracle calls ("edges evaluated")
    group_evaluations: int = 0  # oracle calls on an uncertain edge whose group was not yet evaluated
    policy_calls: int = 0  # aee_star: AEE* decisions computed
    search_seconds: float = 0.0  # the algorithm's own computation by its clock, oracle calls excluded
    oracle_seconds: float = 0.0  # clock time inside evaluate()
    eval_time: float = 0.0  # aee_star: the evaluation time the meta-algorithm accounted (eval_time)


@dataclasses.dataclass
class PathResult:
    """``status``: "solved", "no_path" (no path in the realised graph), "expansion_limit" or "time_limit"."""

    status: str
    path: list
    edges: list
    cost: float
    stats: EdgeStats
    known: dict  # group key -> exists, as learnt from the oracle

    @property
    def found(self) -> bool:
        return self.status == "solved"


@dataclasses.dataclass
class ESPPath:
    cost: float
    path: list
    edges: list
    groups: frozenset  # the uncertain groups it traverses (those not given as known)
    p_exists: float  # P(all of them exist) = p(s) of Alg. 6
    p_shortest: float  # P(it is the realised shortest path; equal costs credited to the earlier one)


@dataclasses.dataclass
class ESPResult:
    """S_sigma in non-decreasing cost and Eq. 7.1. ``path``/``cost``: the member of S_sigma most
    likely to be the realised shortest path (empty/inf when S_sigma is empty)."""

    status: str  # "complete" or "expansion_limit" (then the numbers cover the paths found so far)
    paths: list[ESPPath]
    expected_cost: float  # c*_mu = E_G[c*(G)]: inf as soon as P(no path) > 0, as in the thesis
    p_unreachable: float  # P(no start-goal path in G)
    expected_cost_if_reachable: float  # E_G[c*(G) | a path exists] (nan when p_unreachable == 1)
    path: list
    cost: float
    stats: EdgeStats


class _Augmented:
    """A* over states (x, b): b a bit mask of the uncertain groups the path traversed (bits set only
    for groups unknown when the edge was generated). Knowledge grows (``present``/``absent`` masks):
    a state is valid while b & absent == 0 and its effective groups are b & ~present."""

    def __init__(self, problem, h, stats, known):
        self.P, self.stats = problem, stats
        self._h, self.hm = h or (lambda x: 0.0), {}
        self.known = dict(known or {})
        self.gidx: dict = {}
        self.gkeys: list = []
        self.gp: list[float] = []
        self.rep: list[Edge] = []
        self.present = self.absent = 0
        k0 = (problem.start, 0)
        self.g, self.bp = {k0: 0.0}, {k0: None}
        self.open: list = []
        self.by_b: dict = defaultdict(list)  # raw b -> heap of the same entries (AEE* candidates)
        self.closed: set = set()
        self.closed_at: dict = defaultdict(list)  # x -> [(b, g)]
        self.goals: list = []  # (g, b, key) in the order closed
        self.tie = itertools.count()
        self.version = 0  # bumped when a goal path is saved or a group is learnt
        self._push(k0, 0.0)

    def h(self, x):
        v = self.hm.get(x)
        if v is None:
            v = self.hm[x] = float(self._h(x))
        return v

    def bit(self, e: Edge) -> int:
        gk = group_of(e)
        i = self.gidx.get(gk)
        if i is None:
            i = self.gidx[gk] = len(self.gkeys)
            self.gkeys.append(gk), self.gp.append(float(e.p)), self.rep.append(e)
            if gk in self.known:
                self.learn(i, self.known[gk])
        elif self.gp[i] != e.p:
            raise ValueError(f"group {gk!r}: edges with priors {self.gp[i]} and {e.p}")
        return i

    def learn(self, i: int, exists: bool) -> None:
        self.version += 1
        self.known[self.gkeys[i]] = bool(exists)
        if exists:
            self.present |= 1 << i
        else:
            self.absent |= 1 << i

    def _push(self, key, g):  # ties on f: fewer unknown groups first, then deeper
        ent = (g + self.h(key[0]), (key[1] & ~self.present).bit_count(), -g, next(self.tie), key)
        heapq.heappush(self.open, ent)
        heapq.heappush(self.by_b[key[1]], ent)

    def dominated(self, x, beff: int, g: float) -> bool:
        """Alg. 6 l. 25: a closed valid state at x with a subset of the groups and no larger g."""
        ab, keep = self.absent, ~self.present
        return any(not zb & ab and not (zb & keep & ~beff) and zg <= g for zb, zg in self.closed_at.get(x, ()))

    def goal_pruned(self, beff: int, f: float) -> bool:
        """Alg. 6 l. 50: a goal path with a subset of the groups and cost <= f makes the state useless."""
        ab, keep = self.absent, ~self.present
        return any(not gb & ab and not (gb & keep & ~beff) and gg <= f for gg, gb, _ in self.goals)

    def _alive(self, ent) -> bool:
        f, _, ng, _, key = ent
        if key in self.closed or self.g[key] != -ng or key[1] & self.absent:
            return False
        beff = key[1] & ~self.present
        return not (self.dominated(key[0], beff, -ng) or self.goal_pruned(beff, f))

    def min_f(self) -> float | None:
        while self.open and not self._alive(self.open[0]):
            heapq.heappop(self.open)
        return self.open[0][0] if self.open else None

    def expand_top(self) -> None:
        _, _, ng, _, key = heapq.heappop(self.open)
        x, b, g = key[0], key[1], -ng
        self.closed.add(key)
        self.closed_at[x].append((b, g))
        self.stats.expansions += 1
        if x == self.P.goal:  # l. 46-51: save the path, do not expand
            self.goals.append((g, b, key))
            self.version += 1
            return
        beff = b & ~self.present
        for e in self.P.out_edges(x):
            self.stats.generated += 1
            nb = beff
            if e.p < 1.0:
                m = 1 << self.bit(e)
                if m & self.absent:
                    continue
                if not m & self.present:
                    nb = beff | m
            ck, cg = (e.target, nb), g + e.cost
            if ck in self.closed or self.g.get(ck, INF) <= cg:
                continue
            if self.dominated(e.target, nb, cg) or self.goal_pruned(nb, cg + self.h(e.target)):
                self.stats.pruned += 1
                continue
            self.g[ck], self.bp[ck] = cg, (key, e)
            self._push(ck, cg)

    def incumbent(self):
        """The cheapest goal path whose groups are all known to exist: (cost, key)."""
        best = (INF, None)
        for g, b, key in self.goals:
            if not b & self.absent and not b & ~self.present and g < best[0]:
                best = (g, key)
        return best

    def open_goals(self, below: float) -> list:
        """Goal paths with unknown groups, not refuted, cheaper than ``below``: [(g, eff mask)]."""
        ab, keep = self.absent, ~self.present
        return [(g, b & keep) for g, b, _ in self.goals if not b & ab and b & keep and g < below]

    def frontier(self, below: float) -> dict:
        """Per distinct effective group set, the cheapest live OPEN f (< below): Sec. 7.6 path-set (a)."""
        best: dict = {}
        for rb in list(self.by_b):
            heap = self.by_b[rb]
            if rb & self.absent:
                del self.by_b[rb]
                continue
            while heap and not self._alive(heap[0]):
                heapq.heappop(heap)
            if not heap:
                del self.by_b[rb]
            elif heap[0][0] < below:
                eff = rb & ~self.present
                best[eff] = min(best.get(eff, INF), heap[0][0])
        return best

    def trace(self, key):
        nodes, edges = [key[0]], []
        while self.bp[key] is not None:
            key, e = self.bp[key]
            nodes.append(key[0]), edges.append(e)
        return nodes[::-1], edges[::-1]


def _bits(m: int):
    while m:
        low = m & -m
        yield low.bit_length() - 1
        m ^= low


def _shortest_distribution(masks: Sequence[int], p: Sequence[float]) -> tuple[list[float], float]:
    """For paths listed by non-decreasing cost with uncertain-group masks, P(path i is the first
    existing one) and P(none exists), by conditioning on one group at a time (exact; groups
    independent). A later path whose mask contains an earlier one's can never come first."""
    memo: dict = {}

    def rec(active: tuple) -> dict:
        if not active:
            return {None: 1.0}
        if active in memo:
            return memo[active]
        i0, m0 = active[0]
        if m0 == 0:
            return {i0: 1.0}
        gi = (m0 & -m0).bit_length() - 1
        bit, pg = 1 << gi, p[gi]
        out: dict = defaultdict(float)
        branches = ((pg, tuple((i, m & ~bit) for i, m in active)), (1.0 - pg, tuple(a for a in active if not a[1] & bit)))
        for w, act in branches:
            if w > 0.0:
                kept = []
                for i, m in act:
                    if not any(not (km & ~m) for _, km in kept):
                        kept.append((i, m))
                for k, v in rec(tuple(kept)).items():
                    out[k] += w * v
        memo[active] = dict(out)
        return memo[active]

    dist = rec(tuple(enumerate(masks)))
    return [dist.get(i, 0.0) for i in range(len(masks))], dist.get(None, 0.0)


def esp_star(
    problem: EdgeProblem, h=None, *, known: Mapping | None = None, max_expansions: int | None = None, clock=time.perf_counter
) -> ESPResult:
    """Expected Shortest Paths* (thesis Alg. 6): every path that can be the shortest, and Eq. 7.1.

    Model: edge costs are fixed and known; each uncertain group exists independently with its prior
    (``known`` fixes some groups; they count as certain). A graph G is a realisation of all groups;
    P(G) is the product of p or 1 - p over groups; c*(G) is its shortest start-goal cost (inf if none).

    What is computed (nothing single is "minimised": the expectation is of a minimum): S_sigma, the
    goal paths that A* on the augmented graph closes before the cheapest path with no uncertain group
    (Alg. 6 l. 42), minus those pruned by dominance -- for every realisation, the cheapest existing
    member of S_sigma is a shortest path of G (Thm. 4); and from it ``expected_cost`` =
    c*_mu = sum_G P(G) c*(G) (Eq. 7.1; inf when P(no path) > 0, as the thesis says), with
    ``p_unreachable`` and ``expected_cost_if_reachable`` = E[c*(G) | a path exists] alongside, and
    per path ``p_shortest`` = P(it is the first existing member of S_sigma). ``path``/``cost`` are the
    member with the largest ``p_shortest``. Probabilities are over groups, not edges: Alg. 6 l. 17
    multiplies p(e) per edge, which double-counts a group crossed twice. COMPUTEEXPECTEDCOST as
    printed (nu = 2^(k - nnz), one subtraction per superset) is exact only for p = 1/2 and no
    overlaps; it is replaced here by exact conditioning on one group at a time (exponential in the
    number of groups on S_sigma in the worst case, like the problem).

    ``h`` must be consistent on the optimistic graph (all edges present), h(goal) = 0; default 0.
    """
    stats = EdgeStats()
    t0 = clock()
    S = _Augmented(problem, h, stats, known)
    status, ver, U = "complete", -1, INF
    while True:
        if ver != S.version:
            ver, U = S.version, S.incumbent()[0]
        mf = S.min_f()
        if mf is None or mf >= U:
            break
        if max_expansions is not None and stats.expansions >= max_expansions:
            status = "expansion_limit"
            break
        S.expand_top()
    keep = ~S.present
    goals = [(g, b & keep, key) for g, b, key in S.goals if not b & S.absent]
    det = [i for i, (_, m, _) in enumerate(goals) if m == 0]
    goals = goals[: det[0] + 1] if det else goals  # nothing after the first certain path matters
    ps, p_none = _shortest_distribution([m for _, m, _ in goals], S.gp)
    paths = []
    for (g, m, key), q in zip(goals, ps):
        nodes, edges = S.trace(key)
        pe = math.prod(S.gp[i] for i in _bits(m))
        paths.append(ESPPath(g, nodes, edges, frozenset(S.gkeys[i] for i in _bits(m)), pe, q))
    reach = sum(q for q in ps)
    cond = sum(q * pth.cost for q, pth in zip(ps, paths)) / reach if reach > 0 else math.nan
    expected = INF if p_none > 0 else cond
    best = max(paths, key=lambda q: (q.p_shortest, -q.cost), default=None)
    stats.search_seconds = clock() - t0
    return ESPResult(status, paths, expected, p_none, cond, best.path if best else [], best.cost if best else INF, stats)


class Candidate(NamedTuple):
    """A candidate path for AEE*: its cost (partial paths: g + h), its uncertain groups, and whether
    it may set the proven bound once its groups are verified (complete=False: never; aee_star passes
    partial paths as complete, as Sec. 7.5 says AEE* treats them)."""

    cost: float
    groups: frozenset
    complete: bool = True


class AEEChoice(NamedTuple):
    group: Hashable | None  # the group to evaluate next (None: nothing worth evaluating)
    expected_area: float  # E[sum_m B(s_m) t(a_m)] under the optimal policy (Eq. 7.3 without 1/T)


def _aee_solve(cands: Sequence[tuple], p: Sequence[float], t: Sequence[float], cap: float) -> tuple[float, int | None]:
    """Optimal SSP of Eq. 7.3 over local group bits: V(s) = min_a B(s) t_a + p_a V(s+) + (1-p_a) V(s-)."""
    memo: dict = {}

    def value(pres: int, abs_: int):
        key = (pres, abs_)
        if key in memo:
            return memo[key]
        lo = hi = INF
        for cost, m, comp in cands:
            if not m & abs_:
                lo = min(lo, cost)
                if comp and not m & ~pres:
                    hi = min(hi, cost)
        B = 1.0 if hi == lo else (cap if hi == INF or lo <= 0 else min(hi / lo, cap))
        acts = 0
        for cost, m, _ in cands:
            if not m & abs_ and cost < hi:
                acts |= m & ~pres
        best = (0.0, None)
        if acts:
            best = (INF, None)
            for i in sorted(_bits(acts)):
                b = 1 << i
                v = (
                    B * t[i]
                    + (p[i] * value(pres | b, abs_)[0] if p[i] > 0 else 0.0)
                    + ((1 - p[i]) * value(pres, abs_ | b)[0] if p[i] < 1 else 0.0)
                )
                if v < best[0] * (1 - 1e-12):
                    best = (v, i)
        memo[key] = best
        return best

    return value(0, 0)


def aee_policy(
    candidates: Sequence[Candidate],
    prior: Mapping,
    eval_time: Mapping | Callable | None = None,
    status: Mapping | None = None,
    *,
    bound_cap: float = 10.0,
) -> AEEChoice:
    """Anytime Edge Evaluation* (Sec. 7.5): the first action of the policy minimising the expected
    area under the suboptimality-bound curve, E[sum_m B(s_m) t(a_m)] (Eq. 7.3; interruption time
    uniform), solved exactly by memoised expectimax over the 3^k statuses of the k candidate groups
    (the thesis uses LAO*; same optimum). B(s) = (cheapest complete candidate all of whose groups are
    known to exist) / (cheapest candidate none of whose groups is known absent), with inf/inf = 1.
    Ambiguity resolved here: while no complete candidate is proven, B = inf for every policy, which
    makes Eq. 7.2 useless; B is capped at ``bound_cap`` (>= 1). Goal states: those where no
    candidate cheaper than the proven one has an unknown group (B = 1 among complete paths).

    ``prior``: group -> p; ``eval_time``: group -> estimated seconds (default 1 each);
    ``status``: group -> bool already known. Ties go to the group of the cheapest candidate.
    """
    if bound_cap < 1:
        raise ValueError("bound_cap must be >= 1")
    status = status or {}
    order = sorted(candidates, key=lambda c: c.cost)
    local: dict = {}
    rows = []
    for c in order:
        if any(status.get(g) is False for g in c.groups):
            continue
        m = 0
        for g in sorted((g for g in c.groups if g not in status), key=repr):
            m |= 1 << local.setdefault(g, len(local))
        rows.append((c.cost, m, c.complete))
    keys = list(local)
    tf = eval_time if callable(eval_time) else (lambda g: 1.0 if eval_time is None else eval_time[g])
    v, i = _aee_solve(rows, [float(prior[g]) for g in keys], [float(tf(g)) for g in keys], bound_cap)
    return AEEChoice(None if i is None else keys[i], v)


def aee_star(
    problem: EdgeProblem,
    h=None,
    *,
    interleave: str = "time",
    eval_time: float | Callable | None = None,
    bound_cap: float = 10.0,
    max_paths: int = 8,
    max_groups: int = 6,
    known: Mapping | None = None,
    max_expansions: int | None = None,
    deadline: float | None = None,
    clock=time.perf_counter,
) -> PathResult:
    """ESP* + AEE* interleaved (Sec. 7.6): the shortest path of the realised graph, or "no_path".

    One augmented A* (:func:`esp_star`'s) runs throughout; evaluations update it in place (a group
    found absent invalidates the states that crossed it, one found present is dropped from their sets).
    It stops when the cheapest goal path with all groups verified costs no more than every live OPEN
    f and every unrefuted goal path: then it is optimal in the realised graph (h consistent on the
    optimistic graph). Each evaluation step asks AEE* (:func:`aee_policy`'s solver) for one group on
    the candidate set -- the proven incumbent, the unrefuted goal paths cheaper than it, and per
    distinct set of unknown groups the cheapest OPEN state (a partial path, taken as a path of cost
    f = g + h, as Sec. 7.5 says: so nothing is evaluated while the cheapest candidate is certain) --
    restricted to the cheapest ``max_paths`` candidates spanning at most ``max_groups`` groups (if the cheapest
    uncertain candidate alone has more, its groups go in ascending t / (1 - p), optimal for one path);
    the oracle is called on one edge of that group; the search then re-plans.

    ``interleave``: "time" -- the thesis's meta-algorithm: search (one expansion) while its cumulative
    time (``clock``, oracle excluded) is at most the cumulative evaluation time, else evaluate (when
    AEE* has nothing to evaluate, search on; a check costs one look at OPEN's top); "paths" -- search
    until no more search can help, then evaluate one group. ``eval_time``: estimated seconds per
    evaluation (a number, or a callable edge -> seconds), used by AEE* and as the meta-algorithm's
    evaluation clock; None: AEE* uses 1 per group and the clock measures the oracle calls.
    Groups of ``known`` are not evaluated. p = 1 edges are never evaluated. ``deadline`` (by
    ``clock``): past it, status "time_limit" with the cheapest goal path verified so far (if any).
    """
    if interleave not in ("time", "paths"):
        raise ValueError("interleave must be 'time' or 'paths'")
    stats = EdgeStats()
    t0 = clock()
    S = _Augmented(problem, h, stats, known)
    t_eval, next_check = 0.0, 0
    tf = eval_time if callable(eval_time) else (lambda e: 1.0 if eval_time is None else float(eval_time))

    def done(status, key):
        stats.search_seconds = clock() - t0 - stats.oracle_seconds
        stats.eval_time = t_eval
        nodes, edges = S.trace(key) if key is not None else ([], [])
        cost = S.g[key] if key is not None else INF
        return PathResult(status, nodes, edges, cost, stats, dict(S.known))

    ver = -1
    while True:
        if ver != S.version:
            ver = S.version
            U, ukey = S.incumbent()
            og = S.open_goals(U)
            og_min = min((g for g, _ in og), default=INF)
        mf = S.min_f()
        if U <= min(INF if mf is None else mf, og_min):
            return done("solved" if ukey is not None else "no_path", ukey)
        if deadline is not None and clock() >= deadline:
            return done("time_limit", ukey)
        can_search = mf is not None and mf < U
        if can_search and interleave == "time":
            t_search = clock() - t0 - stats.oracle_seconds
            # AEE* has something to do only if a candidate cheaper than every certain one is uncertain:
            # the top of OPEN (ties on f put certain states first) or an open goal path below it.
            top_uncertain = S.open[0][4][1] & ~S.present or og_min < mf
            want_eval = t_eval < t_search and stats.expansions >= next_check and bool(top_uncertain)
        else:
            want_eval = not can_search
        if want_eval:
            gi = _choose(S, U, og, max_paths, max_groups, bound_cap, tf)
            stats.policy_calls += 1
            if gi is not None:
                e = S.rep[gi]
                ts = clock()
                exists = problem.evaluate(e)
                stats.oracle_seconds += clock() - ts
                stats.evaluations += 1
                stats.group_evaluations += 1
                t_eval += tf(e) if eval_time is not None else clock() - ts
                S.learn(gi, exists)
                next_check = 0
                continue
            if not can_search:  # cannot happen: an unrefuted goal path below U has an unknown group
                raise AssertionError("aee_star: nothing to search and nothing to evaluate")
            next_check = stats.expansions + 16  # a tie on f with a certain candidate: search a little
        if max_expansions is not None and stats.expansions >= max_expansions:
            return done("expansion_limit", None)
        S.expand_top()


def _choose(S: _Augmented, U: float, og: list, max_paths: int, max_groups: int, cap: float, tf) -> int | None:
    """AEE* on the current candidate set; the global group index to evaluate, or None."""
    cands = [(U, 0, True)] if U < INF else []
    cands += [(g, m, True) for g, m in og]
    cands += [(f, m, True) for m, f in S.frontier(U).items()]  # partial paths count as paths of cost g + h
    cands.sort(key=lambda c: (c[0], c[1].bit_count()))
    rows, union = [], 0
    for c in cands:
        nu = union | c[1]
        if nu.bit_count() > max_groups:
            if union == 0:  # one path with too many groups: fail-first order, t / (1 - p)
                return min(_bits(c[1]), key=lambda i: (tf(S.rep[i]) / max(1e-300, 1 - S.gp[i]), i))
            break
        rows.append(c)
        union = nu
        if len(rows) >= max_paths:
            break
    glob = sorted(_bits(union), key=lambda i: next(k for k, r in enumerate(rows) if r[1] >> i & 1))
    loc = {gi: j for j, gi in enumerate(glob)}
    rows = [(c, sum(1 << loc[i] for i in _bits(m)), comp) for c, m, comp in rows]
    _, j = _aee_solve(rows, [S.gp[i] for i in glob], [tf(S.rep[i]) for i in glob], cap)
    return None if j is None else glob[j]


def lazy_weighted_astar(
    problem: EdgeProblem,
    h=None,
    *,
    w: float = 1.0,
    check_all_edges: bool = True,
    prefer_certain: bool = False,
    max_expansions: int | None = None,
    deadline: float | None = None,
    clock=time.perf_counter,
) -> PathResult:
    """Lazy Weighted A* (Cohen, Phillips & Likhachev 2014): edges are put in OPEN unevaluated, with
    their cost as if they existed; an edge is evaluated only when the (parent, child) entry it leads
    to is popped, i.e. the child is selected for expansion through it; an absent edge is dropped and
    the child waits for its next-best parent entry. With a consistent ``h`` and ``w = 1`` the result
    is the shortest path of the realised graph (``w > 1``: within w, no re-expansions).

    ``check_all_edges`` (default True, the original algorithm, which has no priors): every edge the
    path relies on is passed to the oracle once, p = 1 edges and edges of already evaluated groups
    included (the oracle makes those cheap or not). False: p = 1 edges are trusted and a group's
    first answer is reused for its other edges (one oracle call per group). Ties on f go to the
    deeper entry; with ``prefer_certain``, first to the path with fewer p < 1 edges (the tie rule
    :func:`aee_star` uses, for a like-for-like comparison). Past ``deadline`` (by ``clock``):
    status "time_limit", no path.
    """
    if w < 1:
        raise ValueError("w must be >= 1")
    stats = EdgeStats()
    t0 = clock()
    hm: dict = {}
    hf = h or (lambda x: 0.0)
    edge_ok: dict = {}
    known: dict = {}
    closed: dict = {}  # node -> (g, parent, edge, number of p < 1 edges on its path)
    tie = itertools.count()
    open_ = [(w * hf(problem.start), 0, -0.0, next(tie), problem.start, None, None)]

    def status(e: Edge) -> bool:
        if not check_all_edges and (e.p >= 1.0 or group_of(e) in known):
            return e.p >= 1.0 or known[group_of(e)]
        if e in edge_ok:
            return edge_ok[e]
        ts = clock()
        ok = bool(problem.evaluate(e))
        stats.oracle_seconds += clock() - ts
        stats.evaluations += 1
        if e.p < 1.0 and group_of(e) not in known:
            stats.group_evaluations += 1
            known[group_of(e)] = ok
        edge_ok[e] = ok
        return ok

    def done(status_, x):
        stats.search_seconds = clock() - t0 - stats.oracle_seconds
        if x is None:
            return PathResult(status_, [], [], INF, stats, known)
        nodes, edges = [x], []
        while closed[x][1] is not None:
            edges.append(closed[x][2])
            x = closed[x][1]
            nodes.append(x)
        return PathResult(status_, nodes[::-1], edges[::-1], closed[nodes[0]][0], stats, known)

    while open_:
        _, nu, ng, _, x, parent, e = heapq.heappop(open_)
        if x in closed or (e is not None and not status(e)):
            continue
        if max_expansions is not None and stats.expansions >= max_expansions:
            return done("expansion_limit", None)
        if deadline is not None and clock() >= deadline:
            return done("time_limit", None)
        g = -ng
        closed[x] = (g, parent, e, nu)
        stats.expansions += 1
        if x == problem.goal:
            return done("solved", x)
        for e2 in problem.out_edges(x):
            y = e2.target
            stats.generated += 1
            if y in closed or edge_ok.get(e2) is False or (not check_all_edges and e2.p < 1 and known.get(group_of(e2)) is False):
                continue
            hy = hm.get(y)
            if hy is None:
                hy = hm[y] = float(hf(y))
            cg = g + e2.cost
            heapq.heappush(open_, (cg + w * hy, nu + (e2.p < 1.0) if prefer_certain else 0, -cg, next(tie), y, x, e2))
    return done("no_path", None)
