"""Multi-Heuristic A*: the original shared MHA* (thesis Alg. 7) and Improved MHA* (Alg. 8).

Both take one consistent heuristic ``h`` (the anchor) and any number of arbitrary heuristics
``hs``; both expand a state at most twice (once by the anchor, once by the others together).

- :func:`mha_star` (Aine et al. 2016): a queue per heuristic with keys g + w1 h_i, round robin,
  an inadmissible queue used only while its min key <= w2 * the anchor's; cost <= w1 w2 OPT.
- :func:`improved_mha_star` (Narayanan, Aine & Likhachev 2015): one OPEN list; each round every
  heuristic expands the state it ranks best among the "potential set" (P-SET), then the anchor
  expands OPEN's top. Variants (TERM / PRIORITY / P-SET criteria as in the thesis):

  ``"plus"`` (MHA*++): priority g + w h; P-SET: g + h <= the largest priority the anchor expanded.
  ``"focal"`` (Focal-MHA*): priority g + h (an A* anchor); P-SET: g + h <= w * OPEN's min priority.
  ``"unconstrained"``: priority g + w h; P-SET: all of OPEN.

  Heuristics rank greedily by h_i (``rank="greedy"``: uncalibrated, they need not estimate costs),
  by g + w h_i (``"calibrated"``) or by g + h_i (``"additive"``, for heuristics already inflated).
  Cost <= w OPT for every variant.
"""

from __future__ import annotations

import heapq
import itertools

from perch_jax.search.core import INF, Clock, Graph, Incumbent, Limits, Queue, Result, Stats, expand_children, finish

VARIANTS = ("plus", "focal", "unconstrained")
RANKS = ("greedy", "calibrated", "additive")


def memoize(f):
    """Cache a (deterministic) heuristic per state: keys are recomputed often."""
    cache: dict = {}

    def g(s):
        v = cache.get(s)
        if v is None:
            v = cache[s] = f(s)
        return v

    return g


def mha_star(problem, h, hs, *, w1: float = 1.0, w2: float = 1.0, limits: Limits | None = None, callback=None) -> Result:
    """Shared MHA* (Alg. 7). Cost <= w1 * w2 * OPT."""
    if w1 < 1 or w2 < 1:
        raise ValueError("w1 and w2 must be >= 1")
    heur = [memoize(h or (lambda s: 0.0))] + [memoize(x) for x in hs]
    n = len(heur) - 1
    stats, clock = Stats(), Clock(limits)
    G = Graph(problem)
    inc = Incumbent(callback, clock, stats)
    opens = [Queue() for _ in heur]
    closed_anchor, closed_inad = set(), set()

    def key(s, i):
        g = G.g_of(s)
        return (g + w1 * heur[i](s), -g)

    for i in range(n + 1):
        opens[i].push(problem.start, key(problem.start, i))

    def select(i) -> bool:
        """Expand OPEN_i's top (or settle/close it). Returns False if nothing was there."""
        s = opens[i].top()
        if s is None:
            return False
        before = opens[i].min_key()
        G.settle(s, stats)
        if key(s, i) > before:  # lazily evaluated edge was dearer: update the queues, no expansion
            stats.reinserted += 1
            _insert(s)
            return True
        for q in opens:
            q.remove(s)
        if problem.is_goal(s):  # goals are settled and offered, never closed: a cheaper path may come
            inc.offer(G, s)
            return True
        G.count_expansion(s, stats)
        for child in expand_children(problem, G, stats, s, inc):
            _insert(child)
        (closed_anchor if i == 0 else closed_inad).add(s)
        return True

    def _insert(s):
        if s in closed_anchor:
            return
        k0 = key(s, 0)
        opens[0].push(s, k0)
        if s not in closed_inad:
            for i in range(1, n + 1):
                ki = key(s, i)
                if ki[0] <= w2 * k0[0]:
                    opens[i].push(s, ki)

    while True:
        mk0 = opens[0].min_key()
        if mk0 is None or mk0[0] == INF:
            return finish("solved", G, inc, stats, clock, w1 * w2, inc.cost)
        lower = mk0[0] / w1
        st = clock.status(stats)
        if st:
            return finish(st, G, inc, stats, clock, w1 * w2, lower)
        for i in range(1, n + 1):
            mk0 = opens[0].min_key()
            if mk0 is None or (i > 1 and clock.status(stats)):  # a limit holds per expansion
                break
            mki = opens[i].min_key()
            if mki is not None and mki[0] <= w2 * mk0[0]:
                if inc.cost <= mki[0]:
                    return finish("solved", G, inc, stats, clock, w1 * w2, mk0[0] / w1)
                select(i)
            else:
                if inc.cost <= mk0[0]:
                    return finish("solved", G, inc, stats, clock, w1 * w2, mk0[0] / w1)
                select(0)
        if n == 0:
            if inc.cost <= mk0[0]:
                return finish("solved", G, inc, stats, clock, w1 * w2, mk0[0] / w1)
            select(0)


def improved_mha_star(
    problem,
    h,
    hs,
    *,
    w: float = 1.0,
    variant: str = "focal",
    rank: str = "greedy",
    limits: Limits | None = None,
    callback=None,
) -> Result:
    """Improved MHA* (Alg. 8) in one of VARIANTS. Cost <= w * OPT."""
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}")
    if rank not in RANKS:
        raise ValueError(f"rank must be one of {RANKS}")
    if w < 1:
        raise ValueError("w must be >= 1")
    h = memoize(h or (lambda s: 0.0))
    hs = [memoize(x) for x in hs]
    stats, clock = Stats(), Clock(limits)
    G = Graph(problem)
    inc = Incumbent(callback, clock, stats)
    focal = variant == "focal"
    wp = 1.0 if focal else w  # the anchor's priority weight

    def priority(s):
        g = G.g_of(s)
        return (g + wp * h(s), -g)

    def member_value(s):  # the P-SET test compares this with the current bound
        return G.g_of(s) + h(s)

    rank_w = {"greedy": None, "calibrated": w, "additive": 1.0}[rank]

    def rank_of(s, i):
        return (hs[i](s), G.g_of(s)) if rank_w is None else (G.g_of(s) + rank_w * hs[i](s), 0.0)

    open_ = Queue()
    closed_a, closed_u = set(), set()
    max_closed_priority = 0.0
    tick = itertools.count()
    waiting: list = []  # (member value, tick, state, g) not yet admitted to the P-SET heaps
    ranked = [[] for _ in hs]  # per heuristic: (rank, tick, state, g)

    def bound():
        if variant == "unconstrained":
            return INF
        if focal:
            mk = open_.min_key()
            return w * mk[0] if mk else INF
        return max_closed_priority

    def offer_pset(s):
        g = G.g_of(s)
        heapq.heappush(waiting, (member_value(s), next(tick), s, g))

    def admit():
        b = bound()
        while waiting and waiting[0][0] <= b:
            _, _, s, g = heapq.heappop(waiting)
            if s in open_ and s not in closed_u and G.g_of(s) == g:
                for i in range(len(hs)):
                    heapq.heappush(ranked[i], (rank_of(s, i), next(tick), s, g))

    def insert(s):
        if s in closed_a:
            return
        open_.push(s, priority(s))
        if hs and s not in closed_u:
            offer_pset(s)

    def best_of(i):
        """argmin of rank i over the P-SET (None if the P-SET is empty)."""
        heap = ranked[i]
        b = bound()
        while heap:
            _, _, s, g = heap[0]
            if s not in open_ or s in closed_u or G.g_of(s) != g:
                heapq.heappop(heap)  # stale
                continue
            if member_value(s) > b:  # left the P-SET (the bound fell): wait to be re-admitted
                heapq.heappop(heap)
                offer_pset(s)
                continue
            return s
        return None

    def expand(s, anchor: bool):
        nonlocal max_closed_priority
        p_before = priority(s)
        G.settle(s, stats)
        if priority(s) > p_before:  # lazily evaluated edge was dearer: re-queue, do not expand
            stats.reinserted += 1
            insert(s)
            return
        open_.remove(s)
        if anchor:
            max_closed_priority = max(max_closed_priority, priority(s)[0])
        if problem.is_goal(s):  # goals are settled and offered, never closed: a cheaper path may come
            inc.offer(G, s)
            return
        G.count_expansion(s, stats)
        for child in expand_children(problem, G, stats, s, inc):
            insert(child)
        (closed_a if anchor else closed_u).add(s)

    def term():
        if focal:
            mk = open_.min_key()
            return inc.cost <= (w * mk[0] if mk else INF)
        return inc.cost <= max_closed_priority

    def lower_bound():
        mk = open_.min_key()
        if focal:
            return mk[0] if mk else inc.cost
        return max(max_closed_priority, mk[0] if mk else 0.0) / w

    insert(problem.start)
    while True:
        if term():
            return finish("solved", G, inc, stats, clock, w, lower_bound())
        if len(open_) == 0:
            return finish("solved", G, inc, stats, clock, w, inc.cost)
        st = clock.status(stats)
        if st:
            return finish(st, G, inc, stats, clock, w, lower_bound())
        if hs:
            admit()
            for i in range(len(hs)):
                if i > 0 and clock.status(stats):  # a limit holds per expansion, not per round
                    break
                s = best_of(i)
                if s is not None:
                    expand(s, anchor=False)
            if term() or len(open_) == 0 or clock.status(stats):
                continue
        s = open_.top()
        if s is not None:
            expand(s, anchor=True)
