"""Memoised counts of the scene tree (thesis Sec. 4.5): what an expansion can take from earlier ones, exactly.

Each expansion's scores are kept as a :class:`Batch` under its state's key. A later expansion
reuses them where they cannot have changed:

- the very same partial scene (same placements), scored for another alpha: all counts hold;
- its parent's batch: adding object o changes the parent depth only inside o's image box, and the
  counts read the parent depth only where the candidate is drawn (``cost.edge_counts``), so a
  candidate drawn outside that box has the counts it had there; only the others are rescored.

Residual counts (PERCH's last level) depend on the whole scene and are never reused.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from perch_jax.estimation import solids
from perch_jax.estimation.keys import key_of


@dataclasses.dataclass
class Batch:
    """One expansion's scores: the placements scored against, and per model (N,) arrays of the
    count terms, edge costs, residuals (PERCH's last level, else None) and collision flags, and
    the cost of its "not found" placement."""

    placements: tuple
    counts: dict
    cost: dict
    residual: dict
    colliding: dict
    null: dict


def scatter(values: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    """(n,) values at idx (an increasing subset), zeros elsewhere."""
    if len(idx) == n:
        return np.asarray(values)
    out = np.zeros(n, np.asarray(values).dtype)
    out[idx] = values
    return out


def reusable(tree, s, placed: tuple, residual: bool):
    """(same, prev, box, solid): what earlier expansions give the expansion of state ``s``.

    ``same``: the batch of this very partial scene, from an earlier alpha; ``prev``: the batch of
    its parent (s without its last object o); ``box``: o's image box (None if o covers nothing or
    was "not found"); ``solid``: o's solid and camera pose (``SceneTree.solid_of``; None for
    "not found"), for the collision update.
    """
    if not tree.reuse:
        return None, None, None, None
    same = tree.batches.get(s.key)
    if same is not None and same.placements == placed:
        return same, None, None, None
    if residual or not s.gids:
        return None, None, None, None
    pkey = key_of(s.gids[:-1])
    prev = tree.batches.get(pkey)
    name, P, _, _ = tree.placement(pkey, s.gids[-1])
    expected = placed if P is None else placed[:-1]
    if prev is None or prev.placements != expected:
        return None, None, None, None
    if P is None:
        return None, prev, None, None
    return None, prev, tree.scorer.footprint(tree.scene, placed[-1]), tree.solid_of(placed[-1])


def update_counts(tree, c: dict, prev: Batch, name: str, parent: list, box, solid):
    """(counts, None, colliding) of model c's candidates given parent = prev's scene + one object
    (its image box, and its solid and camera pose as ``SceneTree.solid_of`` gives them)."""
    cfg = tree.cfg
    coll = prev.colliding[name]
    if solid is not None:
        free = np.flatnonzero(~coll)
        coll = coll.copy()
        coll[free] = solids.colliding(tree.solid[name], c["camera"][free], [solid], cfg.collision_tolerance)
    k = prev.counts[name]
    if box is not None:
        # outside residual mode the counts read the parent depth only where the candidate is drawn
        b = tree.scorer.candidate_boxes(c["cid"])
        hit = (b[:, 0] < box[2]) & (b[:, 2] > box[0]) & (b[:, 1] < box[3]) & (b[:, 3] > box[1]) & ~coll
        stale = np.flatnonzero(hit)
        if stale.size:
            res = tree.scorer.score_candidates(c["cid"], parent, stale, clutter=cfg.clutter_mode)
            tree.hypotheses_scored += len(res)
            k = {kk: v.copy() for kk, v in k.items()}
            for kk, v in res.counts.items():
                k[kk][stale] = v
    return k, None, coll
