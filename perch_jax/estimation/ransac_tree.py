"""RANSAC-Tree (thesis ch. 6, Alg. 4-5): multi-object 6-DoF poses from a densifying search tree.

The tree is PERCH's Monotone Scene Generation Tree, but its object poses are not a grid: they are
RANSAC candidates from model-to-scene correspondences (:mod:`perch_jax.estimation.correspondences`),
``cfg.ransac_batch`` more per episode, and any candidate poses a learner gives.

- **Candidates** (:class:`~perch_jax.estimation.ransac.CandidateSource`, Alg. 5). Each batch draws ``cfg.ransac_trials``
  triplets of distinct matches, drops those whose three pairwise distances differ between model
  and scene by more than ``cfg.ransac_inlier_distance`` (no triplet of inliers does, up to twice
  the matches' noise), fits each by Kabsch, refits it on its consensus set (matches within
  ``ransac_inlier_distance``), ranks the distinct poses by consensus and renders the best
  ``4 x ransac_batch``; of those the ``ransac_batch`` cheapest by the depth-image fitness (the
  object's C-PERCH cost alone against the frame) become candidates. With ``cfg.geometric_poses``
  an object's second batch also holds PPF's distinct voted poses (the same fitness filter, among
  those around whose silhouette the scene falls away: ``cfg.geometric_edge_support``,
  :mod:`~perch_jax.estimation.silhouette`). With ``cfg.grid_candidates`` (by default with the
  geometric source) each object's first batch is the grid set-up's cheapest hypotheses (:mod:`~perch_jax.estimation.grid_candidates`).
  The turns of new candidates: :mod:`~perch_jax.estimation.candidate_updates`.
- **Search** (Alg. 4). A state is a multiset of placed candidates (or "not found"); a successor
  adds one object in one of its candidates, its edge cost the C-PERCH cost given the objects
  placed (Eq. 4.2, normalised as Sec. 4.5.3; no lazy edges: there is no ICP), with
  ``cfg.ransac_collisions`` pruned where its solid reaches into a placed object's
  (``cfg.collision_tolerance``, :mod:`~perch_jax.estimation.solids`). The tree keeps the
  monotone order (a successor may hide at most ``occlusion_tolerance`` of its visible pixels of
  the scene before it); ``cfg.contact`` (default) is the thesis's DAG variant, where a successor
  may hide placed objects (objects in contact). Each episode runs Focal-MHA* at w over the tree as
  it stands, every edge cost scored before memoised (the thesis re-opens the expanded states;
  re-searching with the memo costs the same edges once and finds the same paths), then adds a
  batch of candidates for the next object (round robin; within a round, the object whose
  placement in the incumbent costs most first) and lowers w by ``cfg.w_decrement``
  (at least 1). Once there is an answer, an episode has half the time and expansions left; one
  that runs out of them raises w by ``w_decrement`` (at most ``cfg.w``) for the next.
  With ``cfg.edge_search`` "aee" or "lazy-wa" an episode is instead ESP* + AEE* (or Lazy WA*)
  on the tree read as a graph of probabilistic edges (:mod:`perch_jax.estimation.edge_existence`):
  edges at their cost alone, scored given the placed objects only where the search must know
  that they hold.
- **Incumbents**: every episode's answer cheaper than the ones before, with the PAC bound of
  Eq. 6.1 (:func:`~perch_jax.estimation.ransac.pac_of`).
- **Fallback**: no complete scene in the time or expansions (status "fallback"): the cheaper, by
  the tree's edge costs, of the greedy scene (baselines.ransac_greedy) and a depth-first dive (baselines.ransac_dive).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from collections import Counter

import numpy as np

from perch_jax.errors import InputError
from perch_jax.estimation import edge_existence, solids
from perch_jax.estimation.baselines import ransac_dive, ransac_greedy
from perch_jax.estimation.candidate_updates import CandidateUpdates
from perch_jax.estimation.config import EstimatorConfig, ObjectEstimate, Result
from perch_jax.estimation.problem import Frame, search_width_of
from perch_jax.estimation.ransac import CandidateSource, pac_of, rotation_angle
from perch_jax.estimation.tree import State
from perch_jax.scoring.scorer import Placement, Scorer, edge_cost
from perch_jax.search import Limits, Successors, improved_mha_star

__all__ = ["CandidateSource", "RansacTree", "estimate_ransac_tree", "pac_of", "rotation_angle"]  # 3 from ransac

NOT_FOUND = -1
GRID_CANDIDATES_AUTO = 10  # cfg.grid_candidates None with the geometric source (none with given matches)


@dataclasses.dataclass
class CandidateSet:
    """One batch of a model's candidates, rendered in the scorer: ``cid`` its candidate set,
    ``poses`` (n, 4, 4) camera-from-model, ``fitness`` (n,) the cost of each alone."""

    cid: str
    poses: np.ndarray
    fitness: np.ndarray
    source: str  # "ransac", "ppf" (cfg.geometric_poses), "grid" (cfg.grid_candidates) or "given"


class RansacTree:
    """The search problem (``start``, ``is_goal``, ``successors``) over the candidates as they stand.

    A placement is (model, batch, index), index NOT_FOUND for "not found"; a state is a
    :class:`~perch_jax.estimation.tree.State` of placements (multiset equality). ``solid``:
    {model: solids.Solid}, the models whose successors are pruned where their solid reaches more
    than ``cfg.collision_tolerance`` into a placed one's (or one into theirs), as C-PERCH's are.
    """

    def __init__(self, scorer: Scorer, scene, counts: Counter, cfg: EstimatorConfig, n_observed: int, solid=None):
        self.scorer, self.scene, self.counts, self.cfg, self.solid = scorer, scene, counts, cfg, solid or {}
        self.K = sum(counts.values())
        self.n_obs = n_observed
        self.sets: dict[str, list[CandidateSet]] = {m: [] for m in counts}
        self.memo: dict = {}  # (parent key, model, batch) -> (counts, costs, keep) of that batch given the parent
        self.explained: dict = {(): 0}  # state key -> observed points its placements explain (h_overlap)
        self.scored = 0

    # -- candidates ------------------------------------------------------------------------------

    def add(self, model: str, poses: np.ndarray, source: str, keep: int | None = None, admit=None) -> CandidateSet | None:
        """Render ``poses`` (M, 4, 4) of ``model``, score each alone and add the ``keep`` cheapest
        (all when None) as a new batch of candidates; returns it (None if nothing was given or
        admitted). ``admit(cid, i) -> bool``, if given, is asked cheapest first until ``keep``
        are admitted."""
        if len(poses) == 0:
            return None
        cid = self.scorer.add_candidates(self.scene, model, poses)
        res = self.scorer.score_candidates(cid, (), clutter=self.cfg.clutter_mode)
        self.scored += len(poses)
        fit = self._cost(res.counts)
        order = np.argsort(fit, kind="stable")
        if admit is not None:
            order = np.array(list(itertools.islice((i for i in order if admit(cid, int(i))), keep)), np.int64)
            if len(order) == 0:
                self.scorer.drop_candidates(cid)
                return None
        sel = np.sort(order[:keep])
        if len(sel) < len(poses):
            sub = self.scorer.subset_candidates(cid, sel)
            self.scorer.drop_candidates(cid)
            cid, poses, fit = sub, poses[sel], fit[sel]
        cs = CandidateSet(cid, np.asarray(poses), fit, source)
        self.sets[model].append(cs)
        return cs

    def n_candidates(self, model: str) -> int:
        return sum(len(s.poses) for s in self.sets[model])

    def pose(self, ref) -> np.ndarray | None:
        model, b, i = ref
        return None if i == NOT_FOUND else self.sets[model][b].poses[i]

    # -- costs -----------------------------------------------------------------------------------

    def _cost(self, counts: dict) -> np.ndarray:
        return edge_cost(counts, alpha=self.cfg.alpha if self.cfg.clutter_mode else None, normalize=self.cfg.normalize)

    def batch(self, s: State, model: str, b: int) -> tuple[dict, np.ndarray, np.ndarray]:
        """Batch b of ``model``'s candidates given the placements of ``s``: their counts, edge
        costs and whether each may be a successor: shown enough, no dearer than
        ``max_edge_cost``, not colliding with a placed object (``solid``) and, in the monotone
        tree, hiding little of the scene (memoised: a state expanded again costs nothing)."""
        key = (s.key, model, b)
        got = self.memo.get(key)
        if got is None:
            cfg = self.cfg
            k = self.scorer.score_candidates(self.sets[model][b].cid, self.placements(s), clutter=cfg.clutter_mode).counts
            self.scored += len(self.sets[model][b].poses)
            cost = self._cost(k)
            keep = cfg.shown(k) & (cost <= cfg.max_edge_cost)
            if model in self.solid:  # cfg.ransac_collisions (frame_tree gives every model's solid, or none)
                placed = [(self.solid[r[0]], self.pose(r)) for r in s.gids if r[2] != NOT_FOUND]
                keep &= ~solids.colliding(self.solid[model], self.sets[model][b].poses, placed, cfg.collision_tolerance)
            if not cfg.contact:  # the monotone tree: a successor must not hide the scene before it
                keep &= k["n_occluding"] <= np.maximum(3, cfg.occlusion_tolerance * k["n_visible"])
            got = self.memo[key] = (k, cost, keep)
        return got

    def placements(self, s: State) -> list[Placement]:
        return [Placement.of(r[0], self.pose(r)) for r in s.gids if r[2] != NOT_FOUND]

    # -- the search problem ----------------------------------------------------------------------

    @property
    def start(self) -> State:
        return State(())

    def is_goal(self, s: State) -> bool:
        return len(s) == self.K

    def remaining(self, s: State) -> Counter:
        return self.counts - Counter(r[0] for r in s.gids)

    def successors(self, s: State) -> Successors:
        cfg = self.cfg
        placed = set(s.gids)
        children, costs = [], []
        got = self.explained.get(s.key, 0)
        for model, left in self.remaining(s).items():
            if left <= 0:
                continue
            for b in range(len(self.sets[model])):
                k, cost, keep = self.batch(s, model, b)
                for i in np.flatnonzero(keep).tolist():
                    ref = (model, b, i)
                    if ref in placed:
                        continue
                    child = State(s.gids + (ref,))
                    self.explained.setdefault(child.key, got + int(k["n_o"][i]))
                    children.append(child)
                    costs.append(float(cost[i]))
            child = State(s.gids + ((model, NOT_FOUND, NOT_FOUND),))
            self.explained.setdefault(child.key, got)
            children.append(child)
            costs.append(cfg.null_cost)
        return Successors(children, costs, lazy=False)

    def h_depth(self, s: State) -> float:
        return float(self.K - len(s))

    def h_overlap(self, s: State) -> float:
        return max(0.0, 1.0 - self.explained.get(s.key, 0) / max(self.n_obs, 1))

    def edge_terms(self, gids) -> list[tuple]:
        """Along a path of placements: (ref, counts of its edge as a dict, edge cost)."""
        out, prefix = [], []
        for r in gids:
            s = State(tuple(prefix))
            if r[2] == NOT_FOUND:
                out.append((r, {}, self.cfg.null_cost))
            else:
                k, cost, _ = self.batch(s, r[0], r[1])
                out.append((r, {kk: int(v[r[2]]) for kk, v in k.items()}, float(cost[r[2]])))
            prefix.append(r)
        return out


def objects_of(tree: RansacTree, frame: Frame, gids) -> list[ObjectEstimate]:
    out = []
    for ref, terms, cost in tree.edge_terms(gids):
        if ref[2] == NOT_FOUND:
            continue
        P = tree.pose(ref)
        Tt = frame.T_tc @ P
        yaw = math.atan2(Tt[1, 0], Tt[0, 0])
        out.append(ObjectEstimate(ref[0], P, Tt, -1, float(Tt[0, 3]), float(Tt[1, 3]), float(yaw), cost, terms, False))
    return out


def frame_tree(frame: Frame, cfg: EstimatorConfig) -> tuple[RansacTree, str]:
    """The set-up RANSAC-Tree runs on a prepared frame: (an empty tree, its scene handle), the
    frame scored at the search's width as the grid methods' search is (``search_width``, "auto"
    as theirs)."""
    width = search_width_of(frame.pre.observation.camera, list(frame.unique.values()), frame.pre.observation.depth, cfg)
    scene = frame.scorer.add_scene(frame.pre.observation, delta=cfg.delta, scoring_width=cfg.scoring_width if width is None else width)
    counts = Counter(m.name for m in frame.models)
    solid = {n: solids.Solid.of(m.volume, m.radius) for n, m in frame.unique.items()} if cfg.ransac_collisions else None
    return RansacTree(frame.scorer, scene, counts, cfg, frame.scorer.scene(scene).n_observed, solid), scene


def estimate_ransac_tree(frame: Frame, config: EstimatorConfig, *, correspondences=None, candidates=None, on_incumbent=None) -> Result:
    """RANSAC-Tree (module docstring) on a prepared frame (problem.prepare; ``estimate`` calls
    it for ``method="ransac-tree"``) or, with ``config.method == "ransac-greedy"``, the thesis's
    greedy baseline: each object's candidate cheapest alone, no search.

    ``correspondences``: Correspondences per model (a dict or a list); None: the geometric source
    (cfg.geometric, on the object points). ``candidates``: {model: (N, 4, 4)} camera-from-model
    poses from any learner, added to the first episode's. ``on_incumbent(dict)``: every cheaper
    answer, with its episode, w, candidates per model and PAC bound (``pac``).
    """
    cfg = config
    say, t0 = frame.say, frame.t0
    deadline = None if cfg.time_limit is None else t0 + cfg.time_limit
    rng = np.random.default_rng(cfg.seed)
    tree, scene = frame_tree(frame, cfg)
    counts = tree.counts
    updates = CandidateUpdates(tree, frame, scene, cfg, rng, correspondences)
    sources = updates.sources
    for model, poses in (candidates or {}).items():
        if model not in frame.unique:
            raise InputError("candidates", f"unknown model {model!r}")
        P = np.asarray(poses, np.float64).reshape(-1, 4, 4)
        if not np.all(np.isfinite(P)):
            raise InputError("candidates", f"{model}: poses contain NaN or infinity")
        tree.add(model, P, "given")
    n_grid = cfg.grid_candidates if cfg.grid_candidates is not None else (GRID_CANDIDATES_AUTO if correspondences is None else 0)
    if n_grid:  # the grid set-up's cheapest hypotheses, a learner's candidates (grid_candidates.py)
        from perch_jax.estimation.grid_candidates import grid_candidates

        for model, P in grid_candidates(frame, cfg, n_grid).items():
            tree.add(model, P, "grid")
    updates.setup()  # the set-up's batches
    if not sources and not any(tree.sets.values()):
        raise InputError("correspondences", "give correspondences or candidate poses for at least one model")
    setup_seconds = time.perf_counter() - t0
    say(f"RANSAC-Tree: {sum(tree.n_candidates(m) for m in counts)} candidates of {len(counts)} models [{setup_seconds:.1f} s]")

    best, episodes, order = None, [], list(counts)
    w, left = cfg.w, cfg.max_expansions
    max_ep = cfg.ransac_episodes if cfg.ransac_episodes is not None else (None if (deadline or left) else 3 * len(order))
    turns, stale, longest_turn = Counter(), 0, 0.0
    if cfg.method == "ransac-greedy":
        best = dict(ransac_greedy(tree), status="solved", bound=math.inf, lower_bound=0.0)
    memory = edge_existence.Memory()
    while cfg.method != "ransac-greedy":
        # an episode's time and expansions: all that is left until there is an answer, then half,
        # so that an improving search at low w cannot starve the densification after it
        until, budget = deadline, left
        if best is not None:
            until = None if deadline is None else time.perf_counter() + max(0.0, deadline - time.perf_counter()) / 2
            budget = None if left is None else max(1, left // 2)
        if cfg.edge_search == "mha":
            t = None if until is None else max(0.0, until - time.perf_counter())
            res = improved_mha_star(
                tree, None, [tree.h_depth, tree.h_overlap], w=w, variant=cfg.search_variant, limits=Limits(time=t, expansions=budget)
            )
            gids, expanded, extra = (res.goal.gids if res.goal is not None else None), res.stats.expanded, {}
        else:  # ESP* + AEE* or Lazy WA* on the edges' existence (w unused: both exact on the lazy costs)
            res = edge_existence.search(tree, cfg.edge_search, memory, deadline=until, max_expansions=budget)
            gids, expanded, extra = res.gids, res.expanded, {"lazy_cost": res.lazy, "evaluations": res.evaluations, "batches": res.batches}
        pac = pac_of(tree.counts, sources)
        ep = {
            "episode": len(episodes), "w": w, "status": res.status, "cost": res.cost, "expanded": expanded,
            "candidates": {m: tree.n_candidates(m) for m in counts}, "pac": pac["bound"],
            "seconds": round(time.perf_counter() - t0, 3), **extra,
        }  # fmt: skip
        episodes.append(ep)
        if left is not None:
            left -= expanded
        if gids is not None and (best is None or res.cost < best["cost"]):
            best = {"gids": gids, "cost": res.cost, "pac": pac, "episode": ep["episode"]}
            if on_incumbent is not None:
                on_incumbent(
                    {"cost": float(res.cost), "source": "search", "w": w, "episode": ep["episode"], "seconds": ep["seconds"],
                     "pac": pac, "candidates": ep["candidates"],
                     "objects": [o.to_dict() for o in objects_of(tree, frame, gids)]}
                )  # fmt: skip
        if best is not None and cfg.edge_search != "mha":  # exact on the lazy costs; nothing proven over the tree
            best.update(status=res.status, bound=math.inf, lower_bound=0.0)
        elif best is not None:
            # over the tree as the last search saw it (the loop ends before densifying): solved,
            # the best cost <= this search's <= w x the tree's optimum; else cost / its lower bound
            lb = res.lower_bound
            best["status"] = res.status
            best["bound"] = w if res.status == "solved" else (best["cost"] / lb if lb > 0 else math.inf)
            best["lower_bound"] = lb
        say(
            f"episode {ep['episode']}: w {w:g}, {res.status}, cost {res.cost:.4f}, {expanded} expansions, PAC {pac['bound']} [{ep['seconds']:.1f} s]"
        )
        out_of_time = deadline is not None and time.perf_counter() >= deadline
        if out_of_time or (left is not None and left <= 0) or (max_ep is not None and len(episodes) >= max_ep):
            break
        # UPDATECANDIDATEPOSES, then lower w: a turn for an object of those with the fewest turns
        # so far (round robin), the one whose placement in the incumbent costs most (not found:
        # null_cost), so that in a short time limit the objects least explained have theirs first
        need: dict = {}
        for ref, _, c in tree.edge_terms(best["gids"] if best is not None else ()):
            need[ref[0]] = max(need.get(ref[0], -math.inf), c)
        waiting = [m for m in order if updates.has_turns(m)]
        if waiting and deadline is not None and deadline - time.perf_counter() < longest_turn:
            break  # no time for another turn and a search of what it adds
        added, t_turn = 0, time.perf_counter()
        if waiting:
            model = min(waiting, key=lambda m: (turns[m], -need.get(m, 0.0)))
            turns[model] += 1
            added = updates.turn(model)
        longest_turn = max(longest_turn, time.perf_counter() - t_turn)
        stale = 0 if added else stale + 1
        if stale >= 2 * len(order):  # two rounds in which RANSAC gave no new candidate for any object
            break
        if res.status in ("time_limit", "expansion_limit"):  # its half ran out at this w: the next higher
            w = min(cfg.w, w + cfg.w_decrement)
        else:
            w = max(1.0, w - cfg.w_decrement)
    if best is None:  # no complete scene in time: the cheaper of the greedy scene and a dive
        alt = min(ransac_greedy(tree), ransac_dive(tree), key=lambda b: b["cost"])
        best = dict(alt, status="fallback", bound=math.inf, lower_bound=0.0)
    gids = best["gids"]
    objs = objects_of(tree, frame, gids)
    ev = frame.scorer.evaluate(scene, [Placement.of(o.model, o.pose) for o in objs])
    depth = ev.pop("depth")
    stats = {
        "episodes": episodes,
        "expanded": sum(e["expanded"] for e in episodes),
        "edge_search": cfg.edge_search,
        "grid_candidates": n_grid,  # per model, each of the two rankings (0: none)
        "candidates": {m: tree.n_candidates(m) for m in counts},
        "trials": {m: s.trials for m, s in sources.items()},
        "matches": {m: len(src.corr) for m, src in sources.items()},
        "pac": pac_of(tree.counts, sources),  # over the candidates at the end
        "incumbent_episode": best.get("episode"),
        "hypotheses_scored": tree.scored,
        "seconds": round(time.perf_counter() - t0, 3),
        "setup_seconds": round(setup_seconds, 3),
        "not_found": sorted(r[0] for r in gids if r[2] == NOT_FOUND),
    }
    return Result(
        objs, float(best["cost"]), float(best["bound"]), best["status"], cfg.method, frame.T_ct, ev,
        np.where(np.isfinite(depth), depth, 0), frame.scorer.scoring_depth(scene), stats,
    )  # fmt: skip
