"""ESP* + AEE* and Lazy WA* on the RANSAC-Tree (estimation.edge_existence, cfg.edge_search).

Reference independent of both searches: networkx's shortest path over the existence graph
enumerated exhaustively, every edge's existence read straight from the tree's scores given the
parent's objects (kept as a successor, and cost given them <= cost alone + slack).
"""

from __future__ import annotations

import pytest

from perch_jax.errors import InputError
from perch_jax.estimation import edge_existence as EE
from perch_jax.estimation import ransac_tree as RT
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.estimator import estimate

from .test_ransac_tree import _drawn, _errors, stacked  # noqa: F401  (the module's fixture)


def _run(ds, gts, models, corr, **kw):
    trees = []
    orig = RT.RansacTree.__init__

    def spy(self, *a, **k):
        orig(self, *a, **k)
        trees.append(self)

    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, ransac_episodes=1, ransac_batch=3, ransac_trials=100, **kw)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(RT.RansacTree, "__init__", spy)
        res = estimate(ds.observation(1, 0), [models[g.obj_id] for g in gts], cfg, correspondences=corr, camera_from_table=ds.table(1, 0))
    return res, trees[0]


def _exhaustive(tree) -> float:
    """Least lazy cost over start-goal paths whose every edge exists (networkx Dijkstra)."""
    nx = pytest.importorskip("networkx")
    graph, slack = EE.ExistenceGraph(tree), tree.cfg.existence_slack
    G, todo, seen = nx.DiGraph(), [graph.start], {graph.start}
    while todo:
        s = todo.pop()
        for e in graph.out_edges(s):
            if e.p < 1.0:
                ref = e.target.gids[-1]
                _, cost, keep = tree.batch(s, ref[0], ref[1])
                if not (keep[ref[2]] and cost[ref[2]] <= e.cost + slack):
                    continue
            if not G.has_edge(s, e.target) or G[s][e.target]["weight"] > e.cost:
                G.add_edge(s, e.target, weight=e.cost)
            if e.target not in seen and e.target != EE.GOAL:
                seen.add(e.target)
                todo.append(e.target)
    return nx.shortest_path_length(G, graph.start, EE.GOAL, weight="weight")


@pytest.mark.parametrize("mode", ["aee", "lazy-wa"])
def test_the_answer_is_the_least_lazy_cost_path_whose_edges_all_exist(stacked, mode):  # noqa: F811
    """One episode, 3 candidates per object, the DAG variant: the answer's lazy cost equals the
    exhaustive shortest path; its reported cost is the tree's edge costs along it; it asked the
    oracle about fewer edges than the tree has and rendered fewer batches than the exhaustive
    enumeration; nothing is claimed as a bound; the objects are found."""
    ds, gts, models = stacked
    corr = _drawn(ds, gts, models, seed=2)
    res, tree = _run(ds, gts, models, corr, edge_search=mode)
    ep = res.stats["episodes"][0]
    assert res.status == "solved" and res.bound == float("inf") and res.stats["edge_search"] == mode
    gids = tuple(
        (o.model, *next((b, i) for b, cs in enumerate(tree.sets[o.model]) for i, p in enumerate(cs.poses) if (p == o.pose).all()))
        for o in res.objects
    )
    assert ep["lazy_cost"] == pytest.approx(EE.lazy_cost(tree, gids) + tree.cfg.null_cost * (len(gts) - len(gids)), abs=1e-9)
    rendered = ep["batches"]
    best = _exhaustive(tree)  # scores every remaining batch of every state: the tree's memo now holds them all
    assert ep["lazy_cost"] == pytest.approx(best, abs=1e-9)
    assert rendered < len(tree.memo) and ep["evaluations"] > 0
    assert res.cost == pytest.approx(ep["cost"], abs=1e-9)
    assert res.cost <= ep["lazy_cost"] + len(gts) * tree.cfg.existence_slack + 1e-9
    assert all(e < 0.1 for e in _errors(gts, models, res).values())


def test_edge_search_and_match_count_errors_name_the_field():
    with pytest.raises(InputError, match="edge_search"):
        EstimatorConfig(method="ransac-tree", edge_search="bfs").validate()
    with pytest.raises(InputError, match="existence_slack"):
        EstimatorConfig(method="ransac-tree", existence_slack=-1).validate()
    with pytest.raises(InputError, match="geometric_matches"):
        EstimatorConfig(method="ransac-tree", geometric_matches=2).validate()
