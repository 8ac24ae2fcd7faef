"""Shared pieces of the search algorithms: the problem protocol, bookkeeping, limits and results.

A problem gives a start state, a goal test, and a batch successor function; the search never
looks inside states (they only need to be hashable). Successors come as one batch with their edge
costs, which may be *lazy*: admissible (never over-estimating) cheap costs, the true cost of an
edge being computed by ``problem.evaluate(parent, child)`` only when the child is about to be
expanded (lazy weighted A*, Cohen, Phillips & Likhachev 2014; thesis Sec. 4.5.2).
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
import time
from collections.abc import Callable, Hashable, Sequence
from typing import Any, Protocol

INF = math.inf


@dataclasses.dataclass
class Successors:
    """One expansion's children.

    Attributes:
      states: the children (hashable).
      costs: their edge costs (true, or lower bounds where ``lazy`` says so).
      lazy: per child, whether its cost is a lower bound to be evaluated later (one bool for all).
    """

    states: Sequence[Hashable]
    costs: Sequence[float]
    lazy: Sequence[bool] | bool = False

    def lazy_flags(self) -> list[bool]:
        return [bool(self.lazy)] * len(self.states) if isinstance(self.lazy, bool) else [bool(x) for x in self.lazy]


class Problem(Protocol):
    start: Hashable

    def is_goal(self, state) -> bool: ...

    def successors(self, state) -> Successors: ...


@dataclasses.dataclass
class Limits:
    """Stop after this many seconds or expansions (None: no limit)."""

    time: float | None = None
    expansions: int | None = None


@dataclasses.dataclass
class Stats:
    expanded: int = 0
    generated: int = 0
    evaluated: int = 0  # lazy edges whose true cost was computed
    reinserted: int = 0  # lazily evaluated states put back instead of expanded
    max_expansions_of_a_state: int = 0
    seconds: float = 0.0
    incumbents: list = dataclasses.field(default_factory=list)  # (seconds, cost)

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["incumbents"] = [list(x) for x in self.incumbents]
        return d


@dataclasses.dataclass
class Result:
    """What a search returns.

    Attributes:
      status: "solved", "no_solution", "time_limit" or "expansion_limit".
      path: states from the start to the returned goal (empty when none).
      cost: the path's cost (inf when none).
      bound: the proven factor: cost <= bound * optimal cost. For "solved" it is the algorithm's w
        (or tighter); on a limit it is cost / (a lower bound on the optimal cost), inf if unknown.
      lower_bound: a lower bound on the optimal cost established by the search.
    """

    status: str
    path: list
    cost: float
    bound: float
    lower_bound: float
    stats: Stats

    @property
    def goal(self):
        return self.path[-1] if self.path else None

    @property
    def solved(self) -> bool:
        return self.status == "solved"


class Graph:
    """g-values, back pointers, pending lazy parents and expansion counts of a search.

    ``g`` holds true path costs only. A lazy offer (an admissible estimate of g through some
    parent) waits in ``pending`` until the state is about to be expanded; then :meth:`settle`
    evaluates pending edges cheapest first, as long as one could still beat the true g.
    """

    def __init__(self, problem: Problem):
        self.problem = problem
        self.g: dict = {problem.start: 0.0}
        self.bp: dict = {problem.start: None}
        self.ec: dict = {problem.start: 0.0}  # true cost of the edge (bp[s], s)
        self.pending: dict = {}  # state -> heap of (estimated g, tie, parent)
        self.expansions: dict = {}
        self.tie = itertools.count()

    def g_of(self, s) -> float:
        """The best known g: the true one, or the lowest pending lazy estimate if lower."""
        g = self.g.get(s, INF)
        p = self.pending.get(s)
        return min(g, p[0][0]) if p else g

    def is_settled(self, s) -> bool:
        return not self.pending.get(s)

    def relax(self, parent, child, cost: float, lazy: bool) -> bool:
        """Offer a path to child through parent; True when child's best known g decreased."""
        before = self.g_of(child)
        new = self.g[parent] + float(cost)
        if lazy:
            if new < self.g.get(child, INF):
                heapq.heappush(self.pending.setdefault(child, []), (new, next(self.tie), parent))
        elif new < self.g.get(child, INF):
            self.g[child] = new
            self.bp[child] = parent
            self.ec[child] = float(cost)
            p = self.pending.get(child)
            if p:
                self.pending[child] = [e for e in p if e[0] < new]
                heapq.heapify(self.pending[child])
        return self.g_of(child) < before

    def settle(self, s, stats: Stats) -> None:
        """Evaluate the pending lazy edges of s that could still lower its true g."""
        p = self.pending.pop(s, None)
        while p and p[0][0] < self.g.get(s, INF):
            _, _, parent = heapq.heappop(p)
            cost = float(self.problem.evaluate(parent, s))
            stats.evaluated += 1
            g = self.g[parent] + cost
            if g < self.g.get(s, INF):
                self.g[s] = g
                self.bp[s] = parent
                self.ec[s] = cost

    def path(self, s) -> list:
        out = []
        while s is not None:
            out.append(s)
            s = self.bp[s]
        return out[::-1]

    def count_expansion(self, s, stats: Stats) -> None:
        n = self.expansions.get(s, 0) + 1
        self.expansions[s] = n
        stats.expanded += 1
        stats.max_expansions_of_a_state = max(stats.max_expansions_of_a_state, n)


class Queue:
    """A priority queue of states with updatable keys (entries invalidated by version)."""

    def __init__(self):
        self.heap: list = []
        self.key: dict = {}
        self.count = itertools.count()

    def push(self, s, key: tuple) -> None:
        self.key[s] = key
        heapq.heappush(self.heap, (key, next(self.count), s))

    def remove(self, s) -> None:
        self.key.pop(s, None)

    def __contains__(self, s) -> bool:
        return s in self.key

    def __len__(self) -> int:
        return len(self.key)

    def _clean(self) -> None:
        while self.heap and self.key.get(self.heap[0][2]) != self.heap[0][0]:
            heapq.heappop(self.heap)

    def top(self):
        self._clean()
        return self.heap[0][2] if self.heap else None

    def min_key(self) -> tuple | None:
        self._clean()
        return self.heap[0][0] if self.heap else None

    def pop(self):
        self._clean()
        if not self.heap:
            return None
        _, _, s = heapq.heappop(self.heap)
        del self.key[s]
        return s


class Clock:
    def __init__(self, limits: Limits | None):
        self.limits = limits or Limits()
        self.t0 = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def status(self, stats: Stats) -> str | None:
        if self.limits.time is not None and self.elapsed() >= self.limits.time:
            return "time_limit"
        if self.limits.expansions is not None and stats.expanded >= self.limits.expansions:
            return "expansion_limit"
        return None


class Incumbent:
    """The best goal path found so far, its true cost, reported through an optional callback.

    The path is frozen when offered: later improvements of its ancestors' g do not change it
    (they reach the goal again through relaxation and are offered then).
    """

    def __init__(self, callback: Callable[[float, list], Any] | None, clock: Clock, stats: Stats):
        self.state, self.cost, self.path = None, INF, []
        self.callback, self.clock, self.stats = callback, clock, stats

    def offer(self, graph: Graph, s) -> None:
        if not graph.is_settled(s) or graph.g.get(s, INF) >= self.cost:
            return
        path = graph.path(s)
        cost = sum(graph.ec[x] for x in path[1:])  # the path's own edges (<= g(s))
        if cost >= self.cost:
            return
        self.state, self.cost, self.path = s, cost, path
        self.stats.incumbents.append((round(self.clock.elapsed(), 4), cost))
        if self.callback is not None:
            self.callback(cost, path)


def expand_children(problem, G, stats, s, inc) -> list:
    """Generate s's successors as one batch, relax their edges, offer settled goals to the
    incumbent; returns the children whose g improved."""
    succ = problem.successors(s)
    out = []
    for child, c, lz in zip(succ.states, succ.costs, succ.lazy_flags()):
        stats.generated += 1
        if c == INF:
            continue
        if G.relax(s, child, c, lz):
            if not lz and problem.is_goal(child):
                inc.offer(G, child)
            out.append(child)
    return out


def finish(status, graph, inc, stats, clock, bound, lower) -> Result:
    stats.seconds = clock.elapsed()
    lower = min(lower, inc.cost)  # the optimum may be the incumbent itself
    if inc.state is None:
        return Result("no_solution" if status == "solved" else status, [], INF, INF, lower, stats)
    if status != "solved":
        bound = inc.cost / lower if lower > 0 else (1.0 if inc.cost == 0 else INF)
    return Result(status, inc.path, inc.cost, bound, lower, stats)
