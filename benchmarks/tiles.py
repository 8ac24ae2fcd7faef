"""Sliding-tile puzzles: a classic domain for the search library (thesis Sec. 8.4.3).

States are tuples of tile numbers in row-major order, 0 the blank; the goal is (1, 2, ..., n*n-1, 0).
The consistent heuristic is Manhattan distance plus linear conflicts (per row and column, two moves
for every tile that must leave the line to let the others pass: line length minus its longest
increasing run of goal positions). The inadmissible heuristics are built as in the thesis: a
database of configurations reached by random walks of k steps from the goal (k between 2 and 10
times the puzzle size), each stored with its path to the goal, split into 8 groups; for an
instance, each group contributes the target tc closest to the start by the consistent heuristic,
and ``h_i(s) = w * h0(s, tc) + k(tc)``. A database configuration knows its way home, so the
puzzle gets a shortcut edge from it to the goal with cost k (the stored path's length).
"""

from __future__ import annotations

import bisect

import numpy as np

from perch_jax.search.core import Successors


def goal_of(n: int) -> tuple:
    return tuple(list(range(1, n * n)) + [0])


class SlidingTiles:
    """An n x n puzzle instance, a Problem for the search library.

    Args:
      start: the start configuration (a permutation of 0..n*n-1, row-major).
      n: the side.
      shortcuts: {configuration: length of a stored path from it to the goal}; such a
        configuration gets the goal as an extra successor at that cost.
    """

    def __init__(self, start: tuple, n: int, shortcuts: dict | None = None):
        self.n = n
        self.start = tuple(start)
        self.goal = goal_of(n)
        if sorted(self.start) != list(range(n * n)):
            raise ValueError(f"start must be a permutation of 0..{n * n - 1}")
        self.shortcuts = dict(shortcuts or {})
        self._h0 = TileDistance([self.goal], n)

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
        costs = [1.0] * len(out)
        k = self.shortcuts.get(s)
        if k is not None and s != self.goal:
            out.append(self.goal)
            costs.append(float(k))
        return Successors(out, costs)

    def h(self, s) -> float:
        """Manhattan distance plus linear conflicts from s to the goal (consistent)."""
        return float(self._h0(s)[0])


def _lis(seq) -> int:
    """Length of the longest strictly increasing subsequence."""
    tails: list = []
    for x in seq:
        i = bisect.bisect_left(tails, x)
        if i == len(tails):
            tails.append(x)
        else:
            tails[i] = x
    return len(tails)


class TileDistance:
    """Manhattan distance plus linear conflicts from a state to each of several targets.

    Calling it with a state returns a (T,) float64 vector (one entry per target), computed with
    numpy for all targets at once and memoised per state (searches ask for the same state often).
    """

    def __init__(self, targets, n: int):
        self.n = n
        N = n * n
        T = len(targets)
        self.GR = np.zeros((T, N), np.int16)  # GR[t, tile]: the tile's row in target t
        self.GC = np.zeros((T, N), np.int16)
        for t, tg in enumerate(targets):
            if sorted(tg) != list(range(N)):
                raise ValueError(f"target {t} must be a permutation of 0..{N - 1}")
            for i, tile in enumerate(tg):
                self.GR[t, tile], self.GC[t, tile] = divmod(i, n)
        self.R = np.repeat(np.arange(n), n).astype(np.int16)
        self.C = np.tile(np.arange(n), n).astype(np.int16)
        # Position pairs (i before j) along a line.
        self.pa, self.pb = (np.array(x) for x in zip(*[(i, j) for i in range(n) for j in range(i + 1, n)]))
        self.cache: dict = {}

    def __call__(self, s) -> np.ndarray:
        v = self.cache.get(s)
        if v is None:
            v = self.cache[s] = self._compute(s)
        return v

    def _compute(self, s) -> np.ndarray:
        n = self.n
        a = np.asarray(s)
        tile = a != 0
        gr, gc = self.GR[:, a], self.GC[:, a]  # (T, N): where each position's tile belongs
        d = ((np.abs(gr - self.R) + np.abs(gc - self.C)) * tile).sum(1).astype(np.float64)
        T = len(d)
        rows = ((gr == self.R) & tile).reshape(T, n, n), gc.reshape(T, n, n)  # (T, line, place)
        cols = ((gc == self.C) & tile).reshape(T, n, n).transpose(0, 2, 1), gr.reshape(T, n, n).transpose(0, 2, 1)
        for inline, along in (rows, cols):
            # Inverted pairs of tiles that are both in their target line: (T, n) per line.
            pa, pb = self.pa, self.pb
            inv = (inline[..., pa] & inline[..., pb] & (along[..., pa] > along[..., pb])).sum(-1)
            d += 2 * inv.sum(1)
            # With 3 or more tiles in a line, pairs can over-count the tiles that must leave it.
            for t, i in zip(*np.nonzero(inv >= 2)):
                seq = along[t, i][inline[t, i]].tolist()
                d[t] += 2 * (len(seq) - _lis(seq) - int(inv[t, i]))
        return d


def random_walk(state, steps, n, rng) -> tuple:
    """Walk the blank `steps` moves at random (never straight back)."""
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
    """A solvable instance: a random walk of `steps` moves from the goal (default 60 n^2, scrambled)."""
    return SlidingTiles(random_walk(goal_of(n), steps or 60 * n * n, n, rng), n)


def database_heuristics(
    puzzle: SlidingTiles, rng, *, w: float = 1.0, groups: int = 8, size: int = 1000, scale: float = 1.0, shortcuts: bool = True
):
    """The thesis's database heuristics for one instance (see the module docstring).

    Returns (anchor, heuristics, puzzle'): the consistent heuristic h0 to the goal; `groups`
    functions ``scale * (w * h0(s, tc_i) + k_i)``; and the instance with shortcut edges from the
    chosen targets to the goal (unless ``shortcuts`` is False). All share one memoised TileDistance, so a state's distances to
    the goal and every target are computed together once.
    """
    n = puzzle.n
    db = []
    for _ in range(size):
        k = int(rng.integers(2 * n, 10 * n + 1))
        db.append((random_walk(puzzle.goal, k, n, rng), k))
    # Groups of similar configurations: consecutive by distance from the goal.
    order = sorted(range(size), key=lambda i: puzzle.h(db[i][0]))
    from_start = TileDistance([c for c, _ in db], n)(puzzle.start)
    chosen = [db[min(ch, key=lambda i: from_start[i])] for ch in np.array_split(np.array(order), groups)]
    dist = TileDistance([puzzle.goal] + [tc for tc, _ in chosen], n)
    extra = {tc: min(k, puzzle.shortcuts.get(tc, k)) for tc, k in chosen} if shortcuts else {}
    hs = [lambda s, i=i + 1, k=k: scale * (w * dist(s)[i] + k) for i, (_, k) in enumerate(chosen)]
    return (lambda s: float(dist(s)[0])), hs, SlidingTiles(puzzle.start, n, {**puzzle.shortcuts, **extra})
