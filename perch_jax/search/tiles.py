"""Sliding-tile puzzles: a classic domain for the search library (thesis Sec. 8.4.3).

States are tuples of tile numbers in row-major order, 0 the blank; the goal is (1, 2, ..., n*n-1, 0).
The consistent heuristic is Manhattan distance plus linear conflicts. Inadmissible heuristics are
built as in the thesis: a database of configurations reached by random walks of k steps from the
goal (k between 2 and 10 times the puzzle size), split into 8 groups; for an instance, each group
contributes the target tc closest to it by the consistent heuristic, and
``h_i(s) = w * h0(s, tc) + k(tc)``.
"""

from __future__ import annotations

import numpy as np

from perch_jax.search.core import Successors


class SlidingTiles:
    """An n x n puzzle instance, a Problem for the search library."""

    def __init__(self, start: tuple, n: int):
        self.n = n
        self.start = tuple(start)
        self.goal = tuple(list(range(1, n * n)) + [0])
        self._gpos = {t: divmod(i, n) for i, t in enumerate(self.goal)}

    def is_goal(self, s) -> bool:
        return s == self.goal

    def successors(self, s) -> Successors:
        n = self.n
        z = s.index(0)
        r, c = divmod(z, n)
        out = []
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            rr, cc = r + dr, c + dc
            if 0 <= rr < n and 0 <= cc < n:
                j = rr * n + cc
                t = list(s)
                t[z], t[j] = t[j], 0
                out.append(tuple(t))
        return Successors(out, [1.0] * len(out))

    def h(self, s, target=None) -> float:
        """Manhattan distance plus linear conflicts from s to target (default the goal)."""
        return manhattan_lc(s, target or self.goal, self.n)


def manhattan_lc(s, target, n) -> float:
    pos = {t: divmod(i, n) for i, t in enumerate(target)}
    d = 0
    rows = [[] for _ in range(n)]
    cols = [[] for _ in range(n)]
    for i, t in enumerate(s):
        if t == 0:
            continue
        r, c = divmod(i, n)
        gr, gc = pos[t]
        d += abs(r - gr) + abs(c - gc)
        if r == gr:
            rows[r].append(gc)
        if c == gc:
            cols[c].append(gr)
    conflicts = 0
    for line in rows + cols:
        for a in range(len(line)):
            for b in range(a + 1, len(line)):
                if line[a] > line[b]:
                    conflicts += 1
    return float(d + 2 * conflicts)


def random_walk(state, steps, n, rng) -> tuple:
    s = list(state)
    z = s.index(0)
    prev = -1
    for _ in range(steps):
        r, c = divmod(z, n)
        nb = [
            rr * n + cc
            for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1))
            if 0 <= rr < n and 0 <= cc < n and rr * n + cc != prev
        ]
        j = nb[rng.integers(len(nb))]
        s[z], s[j] = s[j], 0
        prev, z = z, j
    return tuple(s)


def random_instance(n: int, rng, steps: int | None = None) -> SlidingTiles:
    """A solvable instance: a long random walk from the goal (so that solvability is certain)."""
    goal = tuple(list(range(1, n * n)) + [0])
    return SlidingTiles(random_walk(goal, steps or 60 * n * n, n, rng), n)


def inadmissible_heuristics(puzzle: SlidingTiles, rng, w: float = 1.0, groups: int = 8, size: int = 1000, scale: float = 1.0):
    """The thesis's database heuristics for one instance (see the module docstring)."""
    n = puzzle.n
    db = []
    for _ in range(size):
        k = int(rng.integers(2 * n, 10 * n + 1))
        db.append((random_walk(puzzle.goal, k, n, rng), k))
    # Groups of similar configurations: by distance from the goal (an ordering the heuristic gives).
    order = sorted(range(size), key=lambda i: puzzle.h(db[i][0]))
    chunks = np.array_split(np.array(order), groups)
    hs = []
    for ch in chunks:
        best = min(ch, key=lambda i: manhattan_lc(puzzle.start, db[i][0], n))
        tc, k = db[best]
        hs.append(lambda s, tc=tc, k=k: scale * (w * manhattan_lc(s, tc, n) + k))
    return hs
