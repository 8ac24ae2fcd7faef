"""The baselines: greedy (best single-object pose per object) and brute-force ICP without rendering;
for the RANSAC-Tree (estimation.ransac_tree) the thesis's greedy baseline and a depth-first dive."""

from __future__ import annotations

import itertools
import math
from collections import Counter

import numpy as np
from scipy.spatial import cKDTree

from perch_jax.estimation import solids
from perch_jax.estimation.tree import SceneTree, State
from perch_jax.geometry.volume import sample_surface


def greedy(tree: SceneTree, alpha: float):
    """The best single-object pose per object, no tree search (PERCH 2.0's fast mode), + ICP.

    Returns (gids, cost): each object's pose scored against the scene without the others.
    """
    tree.use_alpha(alpha)
    root = tree.start
    succ = tree.successors(root)
    order = np.argsort(succ.costs, kind="stable")
    chosen: list[int] = []
    left = Counter(tree.problem.counts)
    placed: list[tuple] = []  # (solid, table pose) of the chosen
    for j in order:
        gid = succ.states[j].gids[-1]
        name, i = tree.gid_of[gid]
        if left[name] <= 0:
            continue
        T = tree.cand[name]["table"][i]
        if solids.colliding(tree.solid[name], T[None], placed, tree.cfg.collision_tolerance)[0]:
            continue
        chosen.append(gid)
        placed.append((tree.solid[name], T))
        left[name] -= 1
        if sum(left.values()) == 0:
            break
    # refine each against the scene without the others (they were scored alone)
    cost = 0.0
    for gid in chosen:
        cost += tree.evaluate(root, State((gid,))) if tree.cfg.icp else tree.batch_terms(root.key, gid)[1]
    return chosen, cost


def bf_icp(tree: SceneTree, samples: int = 400, max_orders: int = 720):
    """Brute force ICP without rendering (BFw/oR, Sec. 3.6.3), the thesis's ICP baseline.

    Every grid hypothesis, locally ICP-aligned (the candidate sets already are), is scored by
    its ICP fitness: the mean squared distance (truncated at half a grid step) from the whole
    model's surface samples to the observed cloud, with no rendering, so no reasoning about
    self- or inter-object occlusion. Objects are placed in turn at their fittest location not
    taken by an earlier one; every ordering of the K objects is tried (up to ``max_orders``)
    and the ordering with the lowest total fitness wins. Returns (gids, total fitness).
    """
    tau = tree.cfg.grid_step / 2
    kd = cKDTree(tree.problem.cloud.points)
    fit = {}
    for name, c in tree.cand.items():
        pts, _ = sample_surface(tree.problem.unique[name].mesh, samples, np.random.default_rng(0))
        P = np.einsum("nij,sj->nsi", c["table"][:, :3, :3], pts) + c["table"][:, None, :3, 3]
        d, _ = kd.query(P.reshape(-1, 3), distance_upper_bound=tau, workers=-1)
        fit[name] = (np.minimum(d, tau).reshape(len(P), samples) ** 2).mean(1) / tau**2
    rank = {n: np.argsort(f, kind="stable") for n, f in fit.items()}
    best, best_cost = None, math.inf
    for order in itertools.islice(dict.fromkeys(itertools.permutations([m.name for m in tree.problem.models])), max_orders):
        chosen, placed, total = [], [], 0.0
        for name in order:
            c = tree.cand[name]
            for i in rank[name]:
                if not solids.colliding(tree.solid[name], c["table"][i][None], placed, tree.cfg.collision_tolerance)[0]:
                    chosen.append(c["base"] + int(i))
                    placed.append((tree.solid[name], c["table"][i]))
                    total += float(fit[name][i])
                    break
            else:
                chosen.append(tree.null_gid[name])
                total += 1.0
        if total < best_cost:
            best, best_cost = chosen, total
    return best, best_cost


def ransac_dive(tree) -> dict:
    """A scene completed depth first: from the root, the cheapest successor each time (given the
    objects placed before it, unlike :func:`ransac_greedy`); its cost is the path's through the tree."""
    s, cost = tree.start, 0.0
    while not tree.is_goal(s):
        succ = tree.successors(s)
        j = int(np.argmin(succ.costs))
        s, cost = succ.states[j], cost + float(succ.costs[j])
    return {"gids": s.gids, "cost": cost}


def ransac_greedy(tree) -> dict:
    """The thesis's greedy baseline: each object at its candidate cheapest alone (a replicate
    at the next cheapest), no search; its cost is that path's through the tree, in which a
    placement that is pruned given the objects before it still counts its cost."""
    gids = []
    for m, n in tree.counts.items():
        refs = sorted(((float(f), (m, b, i)) for b, s in enumerate(tree.sets[m]) for i, f in enumerate(s.fitness)))
        gids += [r for _, r in refs[:n]] + [(m, -1, -1)] * max(0, n - len(refs))  # -1: ransac_tree.NOT_FOUND
    gids = tuple(gids)
    return {"gids": gids, "cost": sum(c for _, _, c in tree.edge_terms(gids))}
