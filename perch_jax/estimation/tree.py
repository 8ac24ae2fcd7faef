"""The Monotone Scene Generation Tree (thesis Sec. 3.3-3.5, 4.2, 4.5) as a search problem.

A state is a sequence of placed candidates (equality is set equality); a successor adds one
object that does not occlude the scene so far (R_{i-1} subset of R_i, Eq. 3.4). Successor costs
come as one batch per expanded state: the memoised renders are composed with the parent by min
and scored (Eq. 3.5; C-PERCH Eq. 4.2 with clutter), normalised (Sec. 4.5.3). Successors whose
solid reaches into a placed object's (:mod:`perch_jax.estimation.solids`), or that would be
hidden entirely behind placed objects, are pruned, and so are those that show less than ``min_visible`` of themselves unhidden (a
placement almost entirely behind observed surfaces explains nothing: its object is "not found"
instead, never a cheap hidden guess). Costs are lazy (Sec. 4.5.2): a successor carries the cost
of its grid pose; when it is about to be expanded, its new object is refined by local ICP of its
visible part (matches within half the grid step, Sec. 3.6.2), re-rendered and re-scored, and the
better of the two poses is kept. Counts of earlier expansions are reused where they cannot have changed
(:mod:`perch_jax.estimation.memo`).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from perch_jax.estimation import memo, solids
from perch_jax.estimation.icp import apply_3dof, icp_3dof
from perch_jax.estimation.keys import key_of
from perch_jax.estimation.problem import Problem
from perch_jax.scoring.scorer import Placement, ScoreRequest
from perch_jax.search import Successors


class State:
    """A multiset of placed candidates (order kept for display; equality is multiset equality)."""

    __slots__ = ("gids", "key")

    def __init__(self, gids: tuple):
        self.gids = gids
        self.key = key_of(gids)

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, State) and self.key == other.key

    def __len__(self):
        return len(self.gids)

    def __repr__(self):
        return f"State{self.gids}"


class SceneTree:
    """The search problem over one :class:`Problem` (``start``, ``is_goal``, ``successors``,
    ``evaluate`` for lazy edges), with the costs of the current alpha (:meth:`use_alpha`)."""

    def __init__(self, problem: Problem):
        p = self.problem = problem
        self.cfg, self.scorer, self.scene, self.cam, self.K, self.n_obs = p.cfg, p.scorer, p.scene, p.cam, p.K, p.n_obs
        self.cand, self.gid_of, self.null_gid = p.hyp.cand, p.hyp.gid_of, p.hyp.null_gid
        self.batches: dict = {}  # parent key -> memo.Batch of its expansion
        self.reuse = True  # reuse counts of earlier expansions where they cannot have changed (exact)
        self.null_cost: dict = {}  # (parent key, model) -> cost of its "not found" placement
        # alpha -> its (refined, terms): (parent key, gid) -> refined table pose, and -> counts of
        # refined placements. A refinement is kept if it is cheaper at that alpha, so each alpha
        # of a sweep has its own; use_alpha makes one current as self.refined / self.terms.
        self._by_alpha: dict = {}
        self.use_alpha(p.cfg.alpha)
        self.hypotheses_scored = 0
        self.solid = {n: solids.Solid.of(m.volume, m.radius) for n, m in p.unique.items()}  # for collision tests

    def use_alpha(self, alpha: float) -> None:
        """Make alpha current: its costs, and the refinements its searches kept."""
        self.alpha = alpha
        # single: (parent key, gid) -> (counts, colliding) of an edge scored alone (reorder.py),
        # per alpha since its parent's placements are that alpha's refinements
        self.refined, self.terms, self.evaluated, self.single = self._by_alpha.setdefault(alpha, ({}, {}, {}, {}))

    def forget(self) -> None:
        """Drop what earlier searches memoised (for comparisons that must start afresh)."""
        self.batches, self._by_alpha, self.null_cost, self.hypotheses_scored = {}, {}, {}, 0
        self.use_alpha(self.alpha)

    # -- states ----------------------------------------------------------------------------

    def placement(self, parent_key: tuple, gid: int) -> tuple[str, np.ndarray, np.ndarray, bool]:
        """(model, camera pose, table pose, refined?) of candidate gid added to parent_key (poses
        None for a "not found" placement)."""
        name, i = self.gid_of[gid]
        if i < 0:
            return name, None, None, False
        r = self.refined.get((parent_key, gid))
        if r is not None:
            return name, self.problem.T_ct @ r, r, True
        c = self.cand[name]
        return name, c["camera"][i], c["table"][i], False

    def placements(self, state: State) -> list[Placement]:
        out, prefix = [], []
        for gid in state.gids:
            name, P, _, _ = self.placement(key_of(prefix), gid)
            if P is not None:
                out.append(Placement.of(name, P))
            prefix.append(gid)
        return out

    def remaining(self, state: State) -> Counter:
        have = Counter(self.gid_of[g][0] for g in state.gids)
        return self.problem.counts - have

    def solid_of(self, placement: Placement) -> tuple:
        """(solid, camera pose) of a placed object: what ``solids.colliding`` tests against."""
        return self.solid[placement.model_id], placement.matrix

    # -- costs -----------------------------------------------------------------------------

    def edge_costs(self, counts: dict, residual) -> np.ndarray:
        """(N,) edge costs of counts (N,) per term: Eq. 3.5 / 4.2, normalised as Sec. 4.5.3 when configured."""
        cfg = self.cfg
        jr = counts["j_r"].astype(float)
        jo = counts["j_o"].astype(float)
        c = jr / np.maximum(counts["n_r"], 1) + jo / np.maximum(counts["n_o"], 1) if cfg.normalize else jr + jo
        if cfg.clutter_mode:
            cl = counts["n_clutter"].astype(float)
            c = c + self.alpha * (cl / np.maximum(counts["n_visible"], 1) if cfg.normalize else cl)
        if residual is not None:
            c = c + self.residual_part(residual)
        return c

    def null_edge(self, res=None) -> float:
        """The cost of "not found": ``cfg.null_cost``, plus, given ``res`` (a scoring of the last
        place's candidates with ``residual``, PERCH without clutter), the parent's residual set
        it leaves unexplained (a candidate's residual plus what it explains of that set)."""
        null = self.cfg.null_cost
        if res is not None:
            null += float(self.residual_part(res.residual[:1] + res.counts["res_explained"][:1])[0])
        return null

    def residual_part(self, residual) -> np.ndarray:
        res = np.asarray(residual, float)
        return res / max(self.n_obs / self.K, 1.0) if self.cfg.normalize else res

    def kept(self, k: dict, cost: np.ndarray, rr, coll: np.ndarray) -> np.ndarray:
        """(N,) which of N scored candidates (counts k, edge costs, residuals or None, collision
        flags) the tree keeps as successors: the pruning rules of :meth:`successors`."""
        cfg = self.cfg
        # an object must be seen to be placed: its unhidden pixels (|dR \ dC|) at least
        # min_visible of its drawn ones (and 8), else a placement hidden behind observed
        # surfaces would cost at most alpha, less than "not found"
        keep = ~coll & cfg.shown(k)
        keep &= k["n_occluding"] <= np.maximum(3, cfg.occlusion_tolerance * k["n_visible"])
        return keep & (cost - (self.residual_part(rr) if rr is not None else 0) <= cfg.max_edge_cost)

    def grid_terms(self, parent_key: tuple, gid: int) -> dict:
        """The counts of candidate gid's grid pose (PERCH's residual too) when its parent was
        expanded, or when the edge was scored alone (``single``); {} for "not found"."""
        name, i = self.gid_of[gid]
        if i < 0:
            return {}
        if (parent_key, gid) in self.single:  # scored alone: no batch of these placements at this alpha
            return self.single[(parent_key, gid)][0]
        b = self.batches[parent_key]
        t = {kk: int(v[i]) for kk, v in b.counts[name].items()}
        if b.residual[name] is not None:
            t["residual"] = int(b.residual[name][i])
        return t

    def batch_terms(self, parent_key: tuple, gid: int) -> tuple[dict, float]:
        """(counts, grid cost at the current alpha) of candidate gid (:meth:`grid_terms`)."""
        name, i = self.gid_of[gid]
        if i < 0:
            return {}, self.null_cost.get((parent_key, name), self.cfg.null_cost)
        t = self.grid_terms(parent_key, gid)
        # from the counts: the batch's costs are those of the alpha it was expanded at
        rr = np.array([t["residual"]]) if "residual" in t else None
        return t, float(self.edge_costs({kk: np.array([v]) for kk, v in t.items() if kk != "residual"}, rr)[0])

    # -- the search problem ----------------------------------------------------------------

    @property
    def start(self):
        return State(())

    def is_goal(self, s: State) -> bool:
        return len(s) == self.K

    def successors(self, s: State) -> Successors:
        cfg = self.cfg
        parent = self.placements(s)
        residual = len(s) == self.K - 1 and not cfg.clutter_mode
        placed = tuple(parent)
        same, prev, box, solid = memo.reusable(self, s, placed, residual)
        placed_solids = None  # the placed objects' solids, when a model needs them
        children, costs = [], []
        batch = memo.Batch(placed, {}, {}, {}, {}, {})
        for name, n_left in self.remaining(s).items():
            if n_left <= 0:
                continue
            c = self.cand[name]
            seen = same is not None and name in same.counts
            if seen:
                # this very partial scene was scored before (for another alpha): counts hold
                k, rr, coll = same.counts[name], same.residual[name], same.colliding[name]
            elif prev is not None and name in prev.counts:
                k, rr, coll = memo.update_counts(self, c, prev, name, parent, box, solid)
            else:
                # candidates reaching into a placed object are pruned before they are scored
                placed_solids = [self.solid_of(q) for q in parent] if placed_solids is None else placed_solids
                coll = solids.colliding(self.solid[name], c["camera"], placed_solids, cfg.collision_tolerance)
                free = np.flatnonzero(~coll)
                idx = free if len(free) else np.zeros(1, np.int64)  # one scored all the same: the residual of the null
                res = self.scorer.score_candidates(
                    c["cid"], parent, None if len(idx) == c["n"] else idx, clutter=cfg.clutter_mode, residual=residual
                )
                self.hypotheses_scored += len(res)
                k = {kk: memo.scatter(v, idx, c["n"]) for kk, v in res.counts.items()}
                rr = memo.scatter(res.residual, idx, c["n"]) if residual else None
            cost = self.edge_costs(k, rr)
            keep = self.kept(k, cost, rr, coll)
            batch.counts[name], batch.cost[name], batch.residual[name], batch.colliding[name] = k, cost, rr, coll
            for i in np.flatnonzero(keep).tolist():
                children.append(State(s.gids + (c["base"] + i,)))
                costs.append(float(cost[i]))
            # "not found": explains nothing (and, last, leaves the parent's residual set unexplained)
            null = same.null[name] if seen else self.null_edge(res if residual else None)
            batch.null[name] = null
            children.append(State(s.gids + (self.null_gid[name],)))
            costs.append(null)
            self.null_cost[(s.key, name)] = null
        self.batches[s.key] = batch
        lazy = [cfg.icp and self.gid_of[ch.gids[-1]][1] >= 0 for ch in children]
        return Successors(children, costs, lazy=lazy)

    def evaluate(self, parent: State, child: State) -> float:
        """The lazy edge's true cost: ICP-refine the new object, re-render, re-score; keep the better.

        Memoised per alpha (``self.evaluated``): an edge is evaluated once, however often searches
        meet it. The edge's cost in the tree is then this value; edges never evaluated keep their
        grid-pose cost.
        """
        key = (parent.key, child.gids[-1])
        if key not in self.evaluated:
            self.evaluated[key] = self._evaluate(parent, child)
        return self.evaluated[key]

    def edge_cost(self, parent_key: tuple, gid: int) -> float:
        """The edge's cost as the tree stands: evaluated (lazy) cost if evaluated, else the grid cost."""
        got = self.evaluated.get((parent_key, gid))
        return got if got is not None else self.batch_terms(parent_key, gid)[1]

    def _evaluate(self, parent: State, child: State) -> float:
        gid = child.gids[-1]
        _, grid = self.batch_terms(parent.key, gid)
        name, i = self.gid_of[gid]
        c = self.cand[name]
        pl = self.placements(parent)
        # visible points of the candidate given the parent: memoised render vs the parent depth
        D, (r0, c0) = self.scorer.candidate_render(c["cid"], i)
        h, w = D.shape
        Dp = self.scorer.compose(self.scene, pl)[r0 : r0 + h, c0 : c0 + w]
        vis = np.isfinite(D) & (D < Dp)
        if vis.sum() < 10:
            return grid
        rays = self.cam.rays()[r0 : r0 + h, c0 : c0 + w]
        pts = self.problem.to_table(rays[vis] * D[vis][:, None])
        T0 = c["table"][i]
        dx, dy, dyaw, rms, m = icp_3dof(pts, self.problem.cloud, T0[:2, 3], self.cfg.grid_step / 2, iterations=self.cfg.icp_iterations)
        if m == 0 or (abs(dx) < 1e-4 and abs(dy) < 1e-4 and abs(dyaw) < 1e-4):
            return grid
        T1 = apply_3dof(T0, dx, dy, dyaw)
        residual = len(child) == self.K and not self.cfg.clutter_mode
        req = ScoreRequest(self.scene, name, (self.problem.T_ct @ T1)[None], parent=pl, clutter=self.cfg.clutter_mode, residual=residual)
        res = self.scorer.score(req)
        self.hypotheses_scored += 1
        k = res.counts
        if k["n_occluding"][0] > max(3, self.cfg.occlusion_tolerance * k["n_visible"][0]):
            return grid
        cost = float(self.edge_costs(k, res.residual if residual else None)[0])
        if cost < grid:
            self.refined[(parent.key, gid)] = T1
            self.terms[(parent.key, gid)] = {kk: int(v[0]) for kk, v in k.items()} | (
                {"residual": int(res.residual[0])} if residual else {}
            )
            return cost
        return grid
