"""PERCH, C-PERCH and D2P: multi-object pose estimation as a search over scenes (thesis Ch. 3-5).

``estimate(observation, objects, config)`` runs the whole pipeline:

1. Set-up (:mod:`~perch_jax.estimation.problem`): find the table, keep the points standing on
   it, derive the x-y region; generate, refine and render the hypotheses
   (:mod:`~perch_jax.estimation.hypotheses`).
2. The Monotone Scene Generation Tree (:mod:`~perch_jax.estimation.tree`), with lazy edges and
   memoised counts.
3. Focal-MHA* (Improved MHA*, Alg. 8) with the zero anchor heuristic and the inadmissible
   h_depth and h_overlap (Sec. 3.4.2), plus one heuristic per detection for D2P (Eq. 5.1), finds a
   goal (all K objects placed) whose cost is within w of the best explanation over the grid
   hypotheses, or the best one found when the time limit is hit (if none, a scene completed
   depth first from the root, :func:`dive`).

C-PERCH's pose uncertainty (Eq. 4.7) comes from sweeping alpha: each distinct solution becomes a
pose particle weighted by the prior mass of the alphas that produced it.
"""

from __future__ import annotations

import math
import time

import numpy as np

from perch_jax.estimation import baselines, heuristics
from perch_jax.estimation.config import EstimatorConfig, ObjectEstimate, Result
from perch_jax.estimation.problem import set_up
from perch_jax.estimation.tree import SceneTree
from perch_jax.scene.observation import Observation
from perch_jax.scoring.scorer import Placement
from perch_jax.search import Limits, improved_mha_star


def search(tree: SceneTree, alpha: float, time_limit: float | None):
    """Focal-MHA* over the tree for one alpha (costs depend on alpha; renders do not)."""
    tree.use_alpha(alpha)
    cfg = tree.cfg
    hs = [lambda s: heuristics.h_depth(tree, s), lambda s: heuristics.h_overlap(tree, s)]
    if cfg.method == "d2p":
        hs += heuristics.detection_heuristics(tree)
    return improved_mha_star(tree, None, hs, w=cfg.w, variant="focal", limits=Limits(time=time_limit, expansions=cfg.max_expansions))


def dive(tree: SceneTree, alpha: float, deadline: float | None = None, beam: int = 3):
    """Complete a scene depth first: from the root, add the cheapest successor each time.

    The cheapest ``beam`` successors of a state get their true (lazily refined) cost and the
    best is taken, so the dive reasons about occlusion like the tree search but explores one
    path. It gives an answer when the search found no complete scene in its time. Returns
    (gids, cost).
    """
    tree.use_alpha(alpha)
    s, g = tree.start, 0.0
    while not tree.is_goal(s):
        succ = tree.successors(s)
        order = np.argsort(succ.costs, kind="stable")[:beam]
        best, best_c = None, math.inf
        for j in order:
            child = succ.states[j]
            c = succ.costs[j]
            if succ.lazy[j] and (deadline is None or time.perf_counter() < deadline):
                c = tree.evaluate(s, child)
            if c < best_c:
                best, best_c = child, c
        s, g = best, g + best_c
    return s.gids, g


def objects_of(tree: SceneTree, gids, independent: bool = False) -> list[ObjectEstimate]:
    """The placed objects of a path of gids (each scored given the ones before it, or alone when ``independent``)."""
    out, prefix = [], []
    for gid in gids:
        key = frozenset() if independent else frozenset(prefix)
        name, P, Tt, refined = tree.placement(key, gid)
        _, i = tree.gid_of[gid]
        prefix.append(gid)
        if i < 0:
            tree.not_found.append(name)
            continue
        c = tree.cand[name]
        t = tree.terms.get((key, gid)) or (tree.batch_terms(key, gid)[0] if key in tree.batches else {})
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
    mask=None,
    bounds=None,
    scorer=None,
    progress=None,
) -> Result:
    """Estimate the poses of ``objects`` (a list of ObjectModel; repeat a model for replicates).

    See the module docstring. ``camera_from_table`` skips plane estimation; ``mask`` (image) and
    ``bounds`` (table-frame x_min, x_max, y_min, y_max) restrict the workspace.
    """
    cfg = config or EstimatorConfig()
    t0 = time.perf_counter()
    problem = set_up(
        observation, objects, cfg, camera_from_table=camera_from_table, mask=mask, bounds=bounds, scorer=scorer, progress=progress
    )
    tree = SceneTree(problem)
    say = problem.say
    particles = []
    if cfg.method in ("greedy", "bficp"):
        gids, cost = baselines.greedy(tree, cfg.alpha) if cfg.method == "greedy" else baselines.bf_icp(tree)
        objs = objects_of(tree, gids, independent=True)
        status, bound, st = "solved", math.inf, {}
    else:
        alphas = list(cfg.alpha_sweep) if cfg.alpha_sweep and cfg.clutter_mode else [cfg.alpha]
        runs = []
        # 90 % of what is left to the search; the rest for a dive if it finds no complete scene
        left = None if cfg.time_limit is None else max(0.5, 0.9 * (cfg.time_limit - (time.perf_counter() - t0)))
        for a in alphas:
            res = search(tree, a, None if left is None else left / len(alphas))
            say(
                f"alpha {a:g}: {res.status}, cost {res.cost:.4f}, {res.stats.expanded} expansions, {res.stats.generated} successors [{time.perf_counter() - t0:.1f} s]"
            )
            runs.append((a, res))
        a, res = min(runs, key=lambda r: (r[0] != cfg.alpha, r[1].cost))
        tree.use_alpha(a)  # its refined poses
        st = res.stats.as_dict()
        dived = None
        if res.status != "solved":  # out of time: a scene completed depth first may be better
            dived = dive(tree, a, None if cfg.time_limit is None else t0 + cfg.time_limit)
            say(f"depth-first completion: cost {dived[1]:.4f} [{time.perf_counter() - t0:.1f} s]")
        if dived is not None and (res.goal is None or dived[1] < res.cost):
            gids, cost = dived
            objs = objects_of(tree, gids)
            lb = res.lower_bound
            status = "fallback" if res.goal is None else res.status
            bound = cost / lb if lb > 0 and math.isfinite(lb) else math.inf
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
        hypotheses_scored=tree.hypotheses_scored,
        seconds=round(time.perf_counter() - t0, 3),
        not_found=sorted(set(tree.not_found)),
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


def _particles(tree: SceneTree, runs) -> list:
    """Group the alpha sweep's solutions into weighted pose particles (Eq. 4.7, uniform prior)."""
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
    n = sum(len(g["alphas"]) for g in groups)
    return [{"weight": len(g["alphas"]) / n, "alphas": g["alphas"], "objects": g["objects"]} for g in groups]
