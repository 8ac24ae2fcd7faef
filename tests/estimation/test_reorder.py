"""Re-ordering moves (estimation.reorder) against the tree they claim to stay in.

References: the tree's own full expansions (``SceneTree.successors`` of every prefix, scoring
every successor batch), and an exhaustive enumeration of every goal of a small tree.
"""

from __future__ import annotations

import math
import random

import pytest


@pytest.fixture(scope="module")
def frame(scene):
    """(observation, models) of the estimation tests' synthetic frame (conftest ``scene``)."""
    ds, gts, models = scene
    return ds.observation(1, 0), [models[g.obj_id] for g in gts]


def _trees(frame, n=3, grid_step=0.08, **kw):
    """Two trees over one set-up of the frame's first n objects: one the moves price edges in, one
    that expands every prefix in full."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up
    from perch_jax.estimation.tree import SceneTree

    obs, objs = frame[0], frame[1][:n]
    cfg = EstimatorConfig(grid_step=grid_step, yaw_step_deg=45, time_limit=None, max_edge_cost=1.1, **kw)
    problem = set_up(obs, objs, cfg)
    ref = SceneTree(problem)
    ref.reuse = False  # every batch scored in full
    return SceneTree(problem), ref


def _goals(ref):
    """Every goal path of the tree (gids, cost at the grid poses), depth first."""
    from perch_jax.estimation.tree import State

    out, stack = [], [(State(()), 0.0)]
    while stack:
        s, g = stack.pop()
        if ref.is_goal(s):
            out.append((s.gids, g))
            continue
        succ = ref.successors(s)
        stack += [(c, g + k) for c, k in zip(succ.states, succ.costs)]
    return out


@pytest.mark.parametrize("method", ["cperch", "perch"])
def test_edges_scored_alone_are_the_trees_edges(frame, method):
    """An edge from a prefix the search never expanded, scored alone, has the cost the tree's full
    expansion of that prefix gives it, and is pruned exactly where the expansion prunes it; "not
    found" too, with PERCH's residual at the last level."""
    from perch_jax.estimation import reorder
    from perch_jax.estimation.tree import State

    tree, ref = _trees(frame, method=method, icp=False)
    rng = random.Random(0)
    root = ref.successors(State(()))
    checked = pruned = 0
    for first in rng.sample(list(root.states), 6):
        second = ref.successors(first)
        for mid in rng.sample(list(second.states), 2):
            for s in (first, mid):
                if ref.is_goal(s):
                    continue
                succ = ref.successors(s)
                got = dict(zip((c.gids[-1] for c in succ.states), succ.costs))
                assert s.key not in tree.batches  # the moves' tree scores these edges alone
                for name in ref.remaining(s):
                    c = tree.cand[name]
                    for gid in [tree.null_gid[name]] + rng.sample(range(c["base"], c["base"] + c["n"]), 25):
                        cost = reorder.grid_cost(tree, s, gid)
                        if gid in got:
                            assert cost == pytest.approx(got[gid], abs=1e-12), (s, gid)
                        else:
                            assert math.isinf(cost), (s, gid)
                            pruned += 1
                        checked += 1
    assert checked > 300 and pruned > 0 and tree.single


def test_moves_stay_in_the_tree_and_only_lower_the_cost(frame):
    """From goals of a small tree (every goal enumerated: the reference), the moves return a path
    of that tree at the cost the full expansions give it, never dearer than where they started and
    never below the tree's optimum; with no deadline they finish (complete), and from some
    starts they find a cheaper scene."""
    from perch_jax.estimation import reorder
    from perch_jax.estimation.tree import State

    tree, ref = _trees(frame, 2, method="cperch", icp=False)
    goals = _goals(ref)
    best = min(c for _, c in goals)
    assert len(goals) > 100
    lowered = 0
    for gids, cost in random.Random(1).sample(goals, 12):
        out, c, st = reorder.improve(tree, gids)
        assert st["complete"] and c <= cost + 1e-12 and c >= best - 1e-12
        assert sorted(tree.gid_of[g][0] for g in out) == sorted(tree.gid_of[g][0] for g in gids)
        # the path's cost as the fully expanded tree prices it (each edge one of its successors)
        total = 0.0
        for k, g in enumerate(out):
            succ = ref.successors(State(tuple(out[:k])))
            cost_of = dict(zip((s.gids[-1] for s in succ.states), succ.costs))
            assert g in cost_of, (out, k)
            total += cost_of[g]
        assert c == pytest.approx(total, abs=1e-9)
        assert len(out) == tree.K  # a whole scene: every object placed or not found
        lowered += c < cost - 1e-9
    assert lowered >= 3


def test_the_search_takes_a_cheaper_reordered_scene(frame):
    """With lazy ICP edges and w = 10, the search's first answer on three objects is improved by
    the moves: the search returns the moved scene (a path of the tree, each edge one of the full
    expansion's successors, at the cost its edges give it) and says so in its runs; with
    ``reorder`` off it returns its own first answer. (That the reported bound holds over every
    goal of the tree with the moves on is test_estimate's
    test_reported_bound_holds_over_the_tree_as_the_search_left_it.)"""
    from perch_jax.estimation import reorder
    from perch_jax.estimation.estimator import search
    from perch_jax.estimation.tree import State

    tree, ref = _trees(frame, method="cperch", w=10.0, anytime=False)
    res, runs = search(tree, tree.cfg.alpha, None)
    assert [r["status"] for r in runs] == ["solved", "reorder"] and runs[1]["complete"] and runs[1]["moves"] >= 1
    assert res.cost == pytest.approx(runs[1]["cost"]) and res.cost < runs[0]["cost"] - 0.05
    assert res.cost == pytest.approx(reorder.path_cost(tree, res.goal.gids)) and res.goal.gids == res.path[-1].gids
    for k, g in enumerate(res.goal.gids):
        assert g in {c.gids[-1] for c in ref.successors(State(res.goal.gids[:k])).states}
    off, _ = _trees(frame, method="cperch", w=10.0, anytime=False, reorder=False)
    res_off, runs_off = search(off, off.cfg.alpha, None)
    assert [r["status"] for r in runs_off] == ["solved"] and res_off.cost == pytest.approx(runs[0]["cost"])


def test_the_dive_looks_one_level_ahead(frame):
    """On two objects (the frame's first and third) the dive's first choice is one of the two
    models' cheapest placements at the root, and looking one level ahead it completes the scene
    at the cheapest cost of all the goals that start with either (reference: the tree expanded in
    full, a goal's cost being its two edges); without the look-ahead it ends at the completion of
    the cheaper one alone, dearer on this frame. With no lazy edge to evaluate (no ICP), a deadline
    already past changes nothing: the look-ahead goes on past it."""
    from perch_jax.estimation.estimator import dive
    from perch_jax.estimation.tree import SceneTree, State

    tree, ref = _trees((frame[0], [frame[1][0], frame[1][2]]), 2, method="cperch", icp=False, grid_step=0.05)
    root = ref.successors(State(()))
    first = {}
    for s, c in zip(root.states, root.costs):
        name = ref.gid_of[s.gids[-1]][0]
        if name not in first or c < first[name][1]:
            first[name] = (s, c)
    assert len(first) == 2

    def best_from(starts):
        return min(c + min(ref.successors(s).costs) for s, c in starts)

    gids, cost = dive(tree, tree.cfg.alpha)
    assert dive(SceneTree(tree.problem), tree.cfg.alpha, deadline=0.0) == (gids, cost)  # it looks ahead past a deadline too
    assert len(gids) == 2 and gids[0] in {s.gids[-1] for s, _ in first.values()}
    assert cost == pytest.approx(best_from(first.values()), abs=1e-9)
    greedy = min(first.values(), key=lambda v: v[1])
    g0, c0 = dive(SceneTree(tree.problem), tree.cfg.alpha, look=0)
    assert g0[0] == greedy[0].gids[-1] and c0 == pytest.approx(best_from([greedy]), abs=1e-9)
    assert c0 > cost + 1e-6
