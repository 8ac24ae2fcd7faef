"""A* and weighted A* without re-expansions (Pohl 1970; Likhachev, Gordon & Thrun 2004).

With a consistent heuristic ``h`` and ``w >= 1`` the returned cost is at most ``w`` times the
optimal cost. For ``w > 1`` a state is expanded at most once (its g may still improve, but it is
not put back), which keeps the bound and saves work.
"""

from __future__ import annotations

from perch_jax.search.core import Clock, Graph, Incumbent, Limits, Queue, Result, Stats, expand_children, finish


def astar(problem, h=None, *, w: float = 1.0, limits: Limits | None = None, callback=None) -> Result:
    """Weighted A* over ``problem`` (see perch_jax.search.core.Problem).

    Args:
      h: consistent heuristic state -> float (default 0).
      w: inflation factor; 1 is A* (optimal), > 1 bounds the cost by w * optimal.
      limits: time / expansion limits; the best goal found so far is returned when one is hit.
      callback: called with (cost, path) for every new incumbent.
    """
    if w < 1:
        raise ValueError("w must be >= 1")
    from perch_jax.search.mha import memoize

    h = memoize(h or (lambda s: 0.0))
    stats, clock = Stats(), Clock(limits)
    G = Graph(problem)
    inc = Incumbent(callback, clock, stats)
    open_ = Queue()
    closed: set = set()

    def key(s):
        g = G.g_of(s)
        return (g + w * h(s), -g)

    open_.push(problem.start, key(problem.start))
    while True:
        mk = open_.min_key()
        if mk is None:
            return finish("solved", G, inc, stats, clock, w, inc.cost)
        lower = mk[0] / w
        if inc.cost <= mk[0]:
            return finish("solved", G, inc, stats, clock, w, lower)
        st = clock.status(stats)
        if st:
            return finish(st, G, inc, stats, clock, w, lower)
        s = open_.pop()
        G.settle(s, stats)
        if key(s) > mk:  # its lazy edge cost more than estimated: back in the queue
            stats.reinserted += 1
            open_.push(s, key(s))
            continue
        if problem.is_goal(s):  # goals are settled and offered, never closed: a cheaper path may come
            inc.offer(G, s)
            continue
        closed.add(s)
        G.count_expansion(s, stats)
        for child in expand_children(problem, G, stats, s, inc):
            if child in closed:
                if w > 1:
                    continue  # no re-expansions
                closed.discard(child)
            open_.push(child, key(child))
