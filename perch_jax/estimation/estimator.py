"""PERCH, C-PERCH and D2P: multi-object pose estimation as a search over scenes (thesis Ch. 3-5).

``estimate(observation, objects, config)`` runs the whole pipeline:

1. Set-up (:mod:`~perch_jax.estimation.problem`): find the table, keep the points standing on
   it, derive the x-y region; generate, refine and render the hypotheses
   (:mod:`~perch_jax.estimation.hypotheses`).
2. The Monotone Scene Generation Tree (:mod:`~perch_jax.estimation.tree`), with lazy edges and
   memoised counts.
3. With ``cfg.reorder``, a first answer: a scene completed depth first from the root
   (:func:`dive`), improved by re-ordering moves over the tree's own paths
   (:mod:`~perch_jax.estimation.reorder`, :func:`first_scene`).
4. Focal-MHA* (Improved MHA*, Alg. 8) with the zero anchor heuristic and the inadmissible
   h_depth and h_overlap (Sec. 3.4.2), plus one heuristic per detection for D2P (Eq. 5.1), finds a
   goal (all K objects placed) whose cost is within w of the best explanation over the grid
   hypotheses, or the best one found when the time limit is hit, anytime (:func:`search`; each
   cheaper goal again improved by re-ordering moves). The answer is the cheapest goal of all (if
   the search found none and ``reorder`` is off, a scene completed depth first).

C-PERCH's pose uncertainty (Eq. 4.7) comes from sweeping alpha: each distinct solution becomes a
pose particle weighted by the prior mass of the alphas that produced it.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from perch_jax.errors import InputError
from perch_jax.estimation import baselines, heuristics, reorder
from perch_jax.estimation.config import RANSAC_METHODS, REORDER_SHARE, EstimatorConfig, ObjectEstimate, Result
from perch_jax.estimation.keys import key_of
from perch_jax.estimation.problem import build, prepare
from perch_jax.estimation.tree import SceneTree, State
from perch_jax.scene.observation import Observation
from perch_jax.scoring.scorer import Placement
from perch_jax.search import Limits, improved_mha_star


def search(tree: SceneTree, alpha: float, time_limit: float | None, max_expansions: int | None = None, on_better=None):
    """Improved MHA* over the tree for one alpha (costs depend on alpha; renders do not), anytime:
    ``cfg.search_variant``, Focal-MHA* by default.

    The first search runs at ``cfg.w``. With ``cfg.anytime``, while time and expansions are left
    after a solved search, it searches again with w halved towards 1 (w_k = 1 + (w - 1) / 2^k,
    1 once under 1.05), reusing every memoised count and evaluated edge, and keeps the cheapest
    scene; it stops early only when a search at w = 1 is solved. With neither a time limit nor an
    expansion budget there is nothing to bound a search at w = 1, so it stops at the first
    solution within ``cfg.w``. With ``cfg.reorder``, each search result cheaper than the ones
    before is improved by re-ordering moves (:func:`reorder.improve`) for at most REORDER_SHARE
    of the time left, and runs gets a {w, status "reorder", cost, expanded 0, seconds, moves,
    paths, complete} entry after that search's. ``max_expansions`` (default
    ``cfg.max_expansions``) bounds the expansions of all the searches together. ``on_better(res,
    w)`` is called with every search result cheaper than the ones before (an anytime incumbent).

    Returns (Result, runs): the best result, its ``bound`` and ``lower_bound`` those of the last
    search, over the tree as that search saw it: each edge at its evaluated cost where it was
    evaluated before that search ended (the first ``tree_evaluated`` entries of
    ``tree.evaluated``, which only grows), else at its grid cost. Edges the moves evaluate after
    it are not counted (an evaluation only lowers an edge's cost, so it can lower the optimum).
    runs lists each search as {w, status, cost, expanded, seconds, tree_evaluated}.
    """
    tree.use_alpha(alpha)
    cfg = tree.cfg
    hs = [lambda s: heuristics.h_depth(tree, s), lambda s: heuristics.h_overlap(tree, s)]
    if cfg.method == "d2p":
        hs += heuristics.detection_heuristics(tree)
    deadline = None if time_limit is None else time.perf_counter() + time_limit
    left = cfg.max_expansions if max_expansions is None else max_expansions
    w, best, runs = cfg.w, None, []
    while True:
        t = None if deadline is None else max(0.0, deadline - time.perf_counter())
        res = improved_mha_star(tree, None, hs, w=w, variant=cfg.search_variant, limits=Limits(time=t, expansions=left))
        runs.append(
            {"w": w, "status": res.status, "cost": res.cost, "expanded": res.stats.expanded, "seconds": round(res.stats.seconds, 3)}
            | {"tree_evaluated": len(tree.evaluated)}  # the lazy edges evaluated so far (its bound is over those)
        )
        if best is None or res.cost < best.cost:
            best = res
            if cfg.reorder and res.goal is not None:
                best = _reordered(tree, res, w, deadline, runs)
            if on_better is not None and best.goal is not None:
                on_better(best, w)
        if left is not None:
            left -= res.stats.expanded
        # no limit at all: nothing bounds a search at w = 1, so stop at the first solution within w
        unbounded = deadline is None and left is None
        done = res.status != "solved" or w <= 1.0 or not cfg.anytime or unbounded
        if done or (left is not None and left <= 0) or (deadline is not None and time.perf_counter() >= deadline):
            break
        w = 1 + (w - 1) / 2
        w = 1.0 if w < 1.05 else w
    last = [r for r in runs if r["status"] != "reorder"][-1]
    lb = res.lower_bound
    if best.goal is not None:
        bound = 1.0 if best.cost <= lb else (best.cost / lb if lb > 0 else math.inf)
        if last["status"] == "solved":
            bound = min(bound, w)
        best = dataclasses.replace(best, status=last["status"], bound=bound, lower_bound=lb)
    return best, runs


def _moves(tree: SceneTree, gids, cost: float, w, deadline: float | None, runs: list):
    """Re-ordering moves from the scene ``gids`` of ``cost`` (:func:`reorder.improve`) for at
    most REORDER_SHARE of the time to ``deadline``, the step appended to ``runs`` as {w, status
    "reorder", cost, expanded 0, seconds, moves, paths, complete}. Returns (gids, cost): the
    moved scene, or the given one where the moves price nothing cheaper (past a deadline a
    dive's path has unevaluated lazy edges; evaluated, a refined pose can prune a later edge)."""
    now = time.perf_counter()
    moved, c, st = reorder.improve(tree, gids, None if deadline is None else now + REORDER_SHARE * max(0.0, deadline - now))
    runs.append({"w": w, "status": "reorder", "cost": c, "expanded": 0} | st)
    return (tuple(moved), c) if c < cost else (tuple(gids), cost)


def _reordered(tree: SceneTree, res, w: float, deadline: float | None, runs: list):
    """``res`` with its goal replaced by the cheapest scene re-ordering moves reach from it
    (:func:`_moves`). The scene is a goal of the same tree, so the search's bounds hold."""
    gids, cost = _moves(tree, res.goal.gids, res.cost, w, deadline, runs)
    if cost >= res.cost:
        return res
    return dataclasses.replace(res, path=[State(gids[:k]) for k in range(len(gids) + 1)], cost=cost)


def first_scene(tree: SceneTree, alpha: float, deadline: float | None = None):
    """A first answer before the search: a scene completed depth first (:func:`dive`), then
    re-ordering moves from it (:func:`reorder.improve`) for at most REORDER_SHARE of the time to
    ``deadline``. Returns ((gids, cost), runs): runs as :func:`search` gives them, {w None, status
    "dive" or "reorder", cost, expanded, seconds, ...}."""
    t = time.perf_counter()
    gids, cost = dive(tree, alpha, deadline)
    runs = [{"w": None, "status": "dive", "cost": cost, "expanded": len(gids), "seconds": round(time.perf_counter() - t, 3)}]
    return _moves(tree, gids, cost, None, deadline, runs), runs


def dive(tree: SceneTree, alpha: float, deadline: float | None = None, beam: int = 3, look: int = 2):
    """Complete a scene depth first: from the root, add one successor each time.

    The choices at a state are each model's cheapest successor (its "not found" placement
    included). The ``beam`` cheapest choices get their true (lazily refined) cost, and the
    ``look`` cheapest of those are scored one level ahead: the choice's cost plus, per model
    left, the cost of its cheapest successor there (times the copies left). The dive takes the
    lowest score. Taking the cheapest of three successors, as it did before it looked ahead, the
    dive placed YCB-Video scene 2's master chef can before its sugar box; after the can, the
    sugar box's cheapest successor cost 0.20 against 0.15 before it (grid poses), and the dive
    ended at cost 0.9885 with the sugar box 0.14 d off. Looking ahead it placed the sugar box
    before the can: cost 0.5643, every object within 0.03 d (BENCHMARKS.md, "A dive that looks
    one level ahead"). Past ``deadline`` (time.perf_counter()) no lazy edge is evaluated (the
    choices compare at their lower bounds), but the dive still looks ahead: one expansion more
    per level (the chosen child's is the next level's), and on YCB-V 2 the difference between
    the sugar box 0.105 d and 0.019 d off. Returns (gids, cost).
    """
    tree.use_alpha(alpha)
    s, g = tree.start, 0.0

    def cheapest_per_model(succ):
        best = {}
        for j, (child, c) in enumerate(zip(succ.states, succ.costs)):
            name = tree.gid_of[child.gids[-1]][0]
            if name not in best or c < succ.costs[best[name]]:
                best[name] = j
        return sorted(best.values(), key=lambda j: (succ.costs[j], j))

    def in_time():
        return deadline is None or time.perf_counter() < deadline

    def score(c, child):  # its cost, and one level ahead the cheapest successor of every model left
        if not look or tree.is_goal(child):
            return c
        nxt, left = tree.successors(child), tree.remaining(child)
        return c + sum(nxt.costs[j] * left[tree.gid_of[nxt.states[j].gids[-1]][0]] for j in cheapest_per_model(nxt))

    while not tree.is_goal(s):
        succ = tree.successors(s)
        choices = []
        for j in cheapest_per_model(succ)[:beam]:
            child, c = succ.states[j], succ.costs[j]
            if succ.lazy[j] and in_time():
                c = tree.evaluate(s, child)
            choices.append((c, child))
        choices.sort(key=lambda o: o[0])
        best_c, best = min(choices[: max(1, look)], key=lambda o: score(*o))
        s, g = best, g + best_c
    return s.gids, g


def objects_of(tree: SceneTree, gids, independent: bool = False) -> list[ObjectEstimate]:
    """The placed objects of a path of gids (each scored given the ones before it, or alone when ``independent``)."""
    out, prefix = [], []
    for gid in gids:
        key = () if independent else key_of(prefix)
        name, P, Tt, refined = tree.placement(key, gid)
        _, i = tree.gid_of[gid]
        prefix.append(gid)
        if i < 0:
            continue
        c = tree.cand[name]
        t = tree.terms.get((key, gid)) or (tree.grid_terms(key, gid) if key in tree.batches or (key, gid) in tree.single else {})
        rest_T = tree.problem.unique[name].resting.transforms[c["rest"][i]]
        yaw = math.atan2(Tt[1, 0], Tt[0, 0]) - math.atan2(rest_T[1, 0], rest_T[0, 0])
        cost = math.nan
        if t:
            cost = float(
                tree.edge_costs({k: np.array([v]) for k, v in t.items()}, np.array([t["residual"]]) if "residual" in t else None)[0]
            )
        x, y, yaw = float(Tt[0, 3]), float(Tt[1, 3]), float((yaw + math.pi) % (2 * math.pi) - math.pi)
        out.append(ObjectEstimate(name, P, Tt, int(c["rest"][i]), x, y, yaw, cost, t, refined))
    return out


def estimate(
    observation: Observation,
    objects,
    config: EstimatorConfig | None = None,
    *,
    camera_from_table=None,
    up=None,
    mask=None,
    bounds=None,
    scorer=None,
    progress=None,
    on_incumbent=None,
    correspondences=None,
    candidates=None,
) -> Result:
    """Estimate the poses of ``objects`` (a list of ObjectModel; repeat a model for replicates).

    See the module docstring. ``camera_from_table`` ((4, 4), +z up from the table) skips plane
    estimation; ``up`` (3 numbers, camera frame) is the direction the table's normal is looked for
    around instead of image-up; ``mask`` (image) and ``bounds`` (table-frame x_min, x_max, y_min,
    y_max) restrict the workspace. ``on_incumbent(dict)`` is called whenever a complete scene
    at ``cfg.alpha`` is found cheaper than the ones before: the first scene (with ``reorder``, a
    dive improved by the moves, before the search), a search's (after its moves), or the
    depth-first completion after a search cut short: ``{"cost", "source" ("search" or
    "dive"), "w" (the search's; None for the dive), "seconds", "objects"}`` (objects as in
    ``Result.to_dict``; their costs may fall later, when the search evaluates their lazy edges).
    With the Focal-MHA* methods the last incumbent is the answer (greedy and bficp report none).

    ``method="ransac-tree"`` (and its baseline "ransac-greedy") estimate 6-DoF poses from
    ``correspondences`` (Correspondences per model; None: the geometric source) and ``candidates``
    ({model: (N, 4, 4) camera-from-model poses} from any learner); see
    :func:`perch_jax.estimation.ransac_tree.estimate_ransac_tree`.
    """
    cfg = config or EstimatorConfig()
    if cfg.method not in RANSAC_METHODS and (correspondences is not None or candidates is not None):
        raise InputError("correspondences", f"correspondences and candidates are for method 'ransac-tree', not {cfg.method!r}")
    t0 = time.perf_counter()
    frame = prepare(
        observation, objects, cfg, camera_from_table=camera_from_table, up=up, mask=mask, bounds=bounds, scorer=scorer, progress=progress
    )
    if cfg.method in RANSAC_METHODS:
        from perch_jax.estimation.ransac_tree import estimate_ransac_tree

        return estimate_ransac_tree(frame, cfg, correspondences=correspondences, candidates=candidates, on_incumbent=on_incumbent)
    problem = build(frame, cfg)
    setup_seconds = time.perf_counter() - t0  # table, preprocessing, hypotheses (ICP, rendering, root cull)
    tree = SceneTree(problem)
    say = problem.say
    particles = []
    if cfg.method in ("greedy", "bficp"):
        gids, cost = baselines.greedy(tree, cfg.alpha) if cfg.method == "greedy" else baselines.bf_icp(tree)
        objs = objects_of(tree, gids, independent=True)
        status, bound, st = "solved", math.inf, {}
    else:
        # the answer is always the one at cfg.alpha (costs of different alphas do not compare);
        # the sweep adds pose particles
        alphas = sorted(set(cfg.alpha_sweep) | {cfg.alpha}) if cfg.alpha_sweep and cfg.clutter_mode else [cfg.alpha]
        runs = []
        # 90 % of what is left to the search; the rest for a dive if it finds no complete scene
        left = None if cfg.time_limit is None else max(0.5, 0.9 * (cfg.time_limit - (time.perf_counter() - t0)))
        anytime, reported, early = {}, [math.inf], None

        def incumbent(gids, cost, source, w=None):
            if on_incumbent is None or cost >= reported[0]:
                return
            reported[0] = cost
            objs = [o.to_dict() for o in objects_of(tree, gids)]
            on_incumbent({"cost": float(cost), "source": source, "w": w, "seconds": round(time.perf_counter() - t0, 3), "objects": objs})

        def better(a):
            if on_incumbent is None or a != cfg.alpha:
                return None
            return lambda r, w: incumbent(r.goal.gids, r.cost, "search", w)

        for a in alphas:
            share, first = None if left is None else left / len(alphas), []
            if cfg.reorder and a == cfg.alpha:  # a first answer before the search: a dive, re-ordered
                t1 = time.perf_counter()
                early, first = first_scene(tree, a, None if share is None else t1 + share)
                incumbent(*early, "dive")
                say(f"depth-first completion, re-ordered: cost {early[1]:.4f} [{time.perf_counter() - t0:.1f} s]")
                # nothing left: no search (given a 0.1-s floor, its two to four expansions took
                # 0.15-1.3 s on the real frames and found no scene cheaper than the first)
                share = None if share is None else max(0.0, share - (time.perf_counter() - t1))
            res, tries = search(tree, a, share, on_better=better(a))
            anytime[a] = first + tries
            say(
                f"alpha {a:g}: {res.status}, cost {res.cost:.4f}, {sum(t['expanded'] for t in tries)} expansions in {len(tries)} searches (w {tries[-1]['w']:g} last) [{time.perf_counter() - t0:.1f} s]"
            )
            runs.append((a, res))
        a, res = next(r for r in runs if r[0] == cfg.alpha)
        tree.use_alpha(a)  # its refined poses
        st = dict(res.stats.as_dict(), searches=anytime[a])
        st["expanded"] = sum(t["expanded"] for t in anytime[a])  # all the searches of this alpha
        dived = early
        if dived is None and res.status != "solved":  # out of time: a scene completed depth first may be better
            dived = dive(tree, a, None if cfg.time_limit is None else t0 + cfg.time_limit)
            say(f"depth-first completion: cost {dived[1]:.4f} [{time.perf_counter() - t0:.1f} s]")
        if dived is not None and (res.goal is None or dived[1] < res.cost):
            gids, cost = dived
            objs = objects_of(tree, gids)
            incumbent(gids, cost, "dive")
            lb = res.lower_bound
            status = "fallback" if res.goal is None else res.status
            bound = cost / lb if lb > 0 and math.isfinite(lb) else math.inf
            if res.goal is not None:  # cheaper than the search's answer, so within its bound too
                bound = min(bound, res.bound)
        else:
            gids = res.goal.gids
            objs = objects_of(tree, gids)
            cost, status, bound = res.cost, res.status, res.bound
        if len(runs) > 1:
            particles = _particles(tree, runs)
    placements = [Placement.of(o.model, o.pose) for o in objs]
    ev = problem.scorer.evaluate(problem.scene, placements)
    depth = ev.pop("depth")
    stats = dict(
        st,
        hypotheses=problem.hyp.n,
        hypotheses_grid=problem.hyp.n_grid,  # before the max_hypotheses budget, ICP and merging
        hypotheses_scored=tree.hypotheses_scored,
        seconds=round(time.perf_counter() - t0, 3),
        setup_seconds=round(setup_seconds, 3),
        unpolished=list(problem.hyp.unpolished),  # polish skipped for time (config.setup_deadline)
        not_found=sorted(tree.gid_of[g][0] for g in gids if tree.gid_of[g][1] < 0),
    )
    return Result(
        objs,
        float(cost),
        float(bound),
        status,
        cfg.method,
        problem.T_ct,
        ev,
        np.where(np.isfinite(depth), depth, 0),
        problem.scorer.scoring_depth(problem.scene),
        stats,
        particles,
    )


def prior_mass(alphas) -> dict:
    """Each alpha's mass under a uniform prior on [min, max] of the sweep: the length of the
    interval of alphas nearer to it than to any other, over (max - min). One alpha: mass 1."""
    a = sorted(set(alphas))
    if len(a) == 1:
        return {a[0]: 1.0}
    edges = [a[0]] + [(x + y) / 2 for x, y in zip(a, a[1:])] + [a[-1]]
    span = a[-1] - a[0]
    return {x: (edges[k + 1] - edges[k]) / span for k, x in enumerate(a)}


def _particles(tree: SceneTree, runs) -> list:
    """Group the alpha sweep's solutions into pose particles weighted by the prior mass of the
    alphas that produced them (Eq. 4.7, uniform prior over the sweep's range)."""
    groups: list[dict] = []
    for a, res in runs:
        if res.goal is None:
            continue
        tree.use_alpha(a)
        objs = objects_of(tree, res.goal.gids)
        key = sorted((o.model, round(o.x / 0.01), round(o.y / 0.01), round(o.yaw / math.radians(10))) for o in objs)
        for g in groups:
            if g["key"] == key:
                g["alphas"].append(a)
                break
        else:
            groups.append({"key": key, "alphas": [a], "objects": objs})
    mass = prior_mass([a for a, res in runs if res.goal is not None])
    return [{"weight": sum(mass[a] for a in g["alphas"]), "alphas": g["alphas"], "objects": g["objects"]} for g in groups]
