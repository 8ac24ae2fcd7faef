"""RANSAC-Tree (estimation.ransac_tree) on a generated stacked scene of demo objects.

References independent of the search: the generator's ground truth (ADD-S), networkx's
shortest path over the explicitly enumerated tree (its successor function expanded exhaustively),
and the user-facing errors by field name.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset
from perch_jax.errors import InputError
from perch_jax.estimation.baselines import ransac_dive, ransac_greedy
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.correspondences import drawn_from_truth
from perch_jax.estimation.estimator import estimate
from perch_jax.geometry.volume import sample_surface


@pytest.fixture(scope="module")
def stacked(tmp_path_factory):
    from perch_jax.data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("stacked")
    cfg = SynthConfig(
        scenes=1, objects=(3, 3), clutter=(1, 1), models="demo", seed=5, wall_probability=0.0, width=320, height=240, scene="stacked"
    )
    generate(root, cfg)
    ds = BopDataset(root)
    gts = ds.ground_truth(1, 0)
    models = {g.obj_id: ds.load_model(g.obj_id) for g in gts}
    return ds, gts, models


def _drawn(ds, gts, models, seed=0, ratio=0.5, n=60):
    rng = np.random.default_rng(seed)
    obs = ds.observation(1, 0)
    cloud = obs.camera.backproject(obs.depth)[obs.depth > 0]
    return [
        drawn_from_truth(
            models[g.obj_id].name,
            sample_surface(models[g.obj_id].mesh, 500, np.random.default_rng(1))[0],
            g.pose,
            n,
            ratio,
            rng,
            scene_points=cloud,
        )
        for g in gts
    ]


def _estimate_with_tree(ds, objs, cfg, **kw):
    """estimate() on the fixture's frame, and the RansacTree it built (to read its candidates)."""
    from perch_jax.estimation import ransac_tree as RT

    trees = []
    orig = RT.RansacTree.__init__

    def spy(self, *a, **k):
        orig(self, *a, **k)
        trees.append(self)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(RT.RansacTree, "__init__", spy)
        res = estimate(ds.observation(1, 0), objs, cfg, camera_from_table=ds.table(1, 0), **kw)
    return res, trees[0]


def _errors(gts, models, res) -> dict:
    out = {}
    for g in gts:
        m = models[g.obj_id]
        pts = np.asarray(m.mesh.vertices)
        e = [M.adds(pts, o.pose, g.pose) / m.diameter for o in res.objects if o.model == m.name]
        out[m.name] = min(e) if e else np.inf
    return out


def test_drawn_matches_find_every_object_and_report_the_pac_bound(stacked):
    """50 % inlier matches: every object within ADD-S 0.1 d; the result carries Eq. 6.1's bound
    for the triplets drawn, incumbents fall in cost, and the greedy baseline is no cheaper."""
    ds, gts, models = stacked
    corr = _drawn(ds, gts, models)
    seen = []
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, ransac_episodes=4, ransac_trials=200)
    res = estimate(
        ds.observation(1, 0),
        [models[g.obj_id] for g in gts],
        cfg,
        correspondences=corr,
        camera_from_table=ds.table(1, 0),
        on_incumbent=seen.append,
    )
    err = _errors(gts, models, res)
    assert all(e < 0.1 for e in err.values()), err
    st = res.stats
    # episode 0 on one batch each; after each of episodes 0-2 one more batch, round robin
    assert len(st["episodes"]) == 4 and st["trials"] == {c.model: 400 for c in corr}
    from perch_jax.estimation.ransac import pac_bound

    assert st["pac"]["bound"] == pytest.approx(pac_bound([0.5] * 3, [st["trials"][c.model] for c in corr], [60] * 3), abs=1e-12)
    assert seen and all(b["cost"] < a["cost"] for a, b in zip(seen, seen[1:])) and seen[-1]["cost"] == pytest.approx(res.cost)
    assert all(s["pac"]["bound"] is not None for s in seen)
    g = estimate(ds.observation(1, 0), [models[g.obj_id] for g in gts], EstimatorConfig(method="ransac-greedy", time_limit=None, ransac_trials=200),
                 correspondences=corr, camera_from_table=ds.table(1, 0))  # fmt: skip
    assert g.method == "ransac-greedy" and len(g.objects) == len(gts)
    assert res.cost <= g.cost + 1e-9


def test_the_search_returns_the_shortest_path_of_the_tree_networkx_finds(stacked):
    """w = 1, one episode, 3 candidates per object: the answer's cost is the shortest root-to-goal
    path of the tree expanded exhaustively (networkx Dijkstra), in both the monotone tree and the
    DAG variant."""
    nx = pytest.importorskip("networkx")
    from perch_jax.estimation import ransac_tree as RT

    ds, gts, models = stacked
    corr = _drawn(ds, gts, models, seed=2)
    for contact in (False, True):
        cfg = EstimatorConfig(
            method="ransac-tree", w=1.0, time_limit=None, ransac_episodes=1, ransac_batch=3, ransac_trials=100, contact=contact
        )
        res, tree = _estimate_with_tree(ds, [models[g.obj_id] for g in gts], cfg, correspondences=corr)
        G, todo, seen = nx.DiGraph(), [tree.start], {tree.start}
        while todo:
            s = todo.pop()
            if tree.is_goal(s):
                G.add_edge(s, "goal", weight=0.0)
                continue
            succ = tree.successors(s)
            for c, w in zip(succ.states, succ.costs):
                if not G.has_edge(s, c) or G[s][c]["weight"] > w:
                    G.add_edge(s, c, weight=w)
                if c not in seen:
                    seen.add(c)
                    todo.append(c)
        best = nx.shortest_path_length(G, tree.start, "goal", weight="weight")
        assert res.status == "solved" and res.bound == 1.0
        assert res.cost == pytest.approx(best, abs=1e-9), (contact, res.cost, best)
        # the fallback's two complete scenes: paths of the same tree, costed by its edges
        for alt in (ransac_dive(tree), ransac_greedy(tree)):
            assert tree.is_goal(RT.State(alt["gids"])) and alt["cost"] >= best - 1e-9
            assert alt["cost"] == pytest.approx(sum(c for _, _, c in tree.edge_terms(alt["gids"])), abs=1e-9)
        # a dive step is the cheapest edge out of its state in the enumerated graph
        s = tree.start
        for ref in ransac_dive(tree)["gids"]:
            nxt = RT.State(s.gids + (ref,))
            assert G[s][nxt]["weight"] == pytest.approx(min(G[s][c]["weight"] for c in G.successors(s)), abs=1e-12)
            s = nxt


def test_no_complete_scene_in_the_budget_falls_back_to_the_cheaper_of_greedy_and_dive(stacked):
    """One expansion cannot reach a goal: the answer is the fallback, the cheaper of the greedy
    scene (each object at its candidate cheapest alone) and the depth-first dive, reproducibly."""

    ds, gts, models = stacked
    corr = _drawn(ds, gts, models, seed=2)
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, max_expansions=1, ransac_trials=100)
    res, tree = _estimate_with_tree(ds, [models[g.obj_id] for g in gts], cfg, correspondences=corr)
    assert res.status == "fallback" and res.bound == float("inf") and len(res.stats["episodes"]) == 1
    want = min(ransac_greedy(tree)["cost"], ransac_dive(tree)["cost"])
    assert res.cost == pytest.approx(want, abs=1e-9)
    assert len(res.objects) == len(gts) - len(res.stats["not_found"])


def test_once_answered_an_episode_has_half_the_budget_left_and_a_cut_one_raises_w(stacked):
    """An expansion budget: the first episode may spend it all; once there is an answer each
    episode gets at most half of what is left (so densification goes on), and one that runs out
    of its half is followed by w + w_decrement (at most cfg.w), a finished one by w - w_decrement
    (at least 1). The budget is never overspent; the rule is exercised (an episode is cut)."""
    import math

    ds, gts, models = stacked
    corr = _drawn(ds, gts, models, seed=2)
    budget = 12  # the episodes of this scene take 4-6 expansions each
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, max_expansions=budget, ransac_trials=100)
    res = estimate(ds.observation(1, 0), [models[g.obj_id] for g in gts], cfg, correspondences=corr, camera_from_table=ds.table(1, 0))
    eps = res.stats["episodes"]
    left, answered = budget, False
    for k, e in enumerate(eps):
        if answered:
            assert e["expanded"] <= max(1, left // 2), [(e["w"], e["status"], e["expanded"]) for e in eps]
        if k + 1 < len(eps):
            cut = e["status"] == "expansion_limit"
            want = min(cfg.w, e["w"] + cfg.w_decrement) if cut else max(1.0, e["w"] - cfg.w_decrement)
            assert eps[k + 1]["w"] == want, k
        left -= e["expanded"]
        answered = answered or math.isfinite(e["cost"])
    assert left >= 0 and answered
    assert any(e["status"] == "expansion_limit" for e in eps[:-1]), [(e["w"], e["status"], e["expanded"], e["cost"]) for e in eps]


def test_same_seed_same_answer_and_clear_errors(stacked):
    ds, gts, models = stacked
    corr = _drawn(ds, gts, models, seed=3)
    objs = [models[g.obj_id] for g in gts]
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, ransac_episodes=2, ransac_trials=100, seed=7)
    a = estimate(ds.observation(1, 0), objs, cfg, correspondences=corr, camera_from_table=ds.table(1, 0))
    b = estimate(ds.observation(1, 0), objs, cfg, correspondences=corr, camera_from_table=ds.table(1, 0))
    assert [o.model for o in a.objects] == [o.model for o in b.objects]
    assert all(np.array_equal(x.pose, y.pose) for x, y in zip(a.objects, b.objects)) and a.cost == b.cost
    given = {corr[0].model: np.array([gts[0].pose])}  # a learner's candidate: the truth itself, no matches
    c = estimate(ds.observation(1, 0), objs, cfg, candidates=given, correspondences=corr[1:], camera_from_table=ds.table(1, 0))
    assert _errors(gts, models, c)[corr[0].model] < 0.01
    with pytest.raises(InputError, match="correspondences"):
        estimate(ds.observation(1, 0), objs, EstimatorConfig(), correspondences=corr)
    with pytest.raises(InputError, match="correspondences.model"):
        bad = drawn_from_truth("nope", np.zeros((5, 3)) + np.arange(5)[:, None] * 0.01, np.eye(4), 10, 0.5, np.random.default_rng(0))
        estimate(ds.observation(1, 0), objs, cfg, correspondences=[bad], camera_from_table=ds.table(1, 0))
    with pytest.raises(InputError, match="candidates"):
        estimate(ds.observation(1, 0), objs, cfg, candidates={"nope": np.eye(4)[None]}, camera_from_table=ds.table(1, 0))
    with pytest.raises(InputError, match="ransac_batch"):
        EstimatorConfig(method="ransac-tree", ransac_batch=0).validate()


def test_without_correspondences_the_geometric_matches_are_used(stacked):
    """No correspondences given: each model is matched to the frame's object points by point pair
    features (cfg.geometric "ppf"; FPFH's matches are checked against Open3D in
    test_descriptors); the run completes, reports its matches and their estimated inlier ratios
    (flagged as estimated), and finds at least one object within 0.1 d."""
    ds, gts, models = stacked
    objs = [models[g.obj_id] for g in gts]
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, ransac_episodes=2)
    res = estimate(ds.observation(1, 0), objs, cfg, camera_from_table=ds.table(1, 0))
    st = res.stats
    assert st["grid_candidates"] == 10  # None (auto): the grid set-up's candidates with the geometric source
    assert set(st["matches"]) == {m.name for m in objs} and all(3 <= n <= 100 for n in st["matches"].values())
    assert st["pac"]["estimated"] is True and all(0 <= r <= 1 for r in st["pac"]["inlier_ratios"].values())
    assert min(_errors(gts, models, res).values()) < 0.1
    # geometric_poses: each model's second batch (its turn after the first search) holds the
    # votes' distinct poses rendered, the ransac_batch cheapest alone kept, no two of them one pose
    # by distinct_poses' relation, and that turn's RANSAC draws too (two batches' trials each);
    # grid candidates off, so that a model's batches are RANSAC's and PPF's only
    from perch_jax.estimation.ransac import distinct_poses

    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, ransac_episodes=1 + len(objs), geometric_poses=True, grid_candidates=0)
    res2, tree = _estimate_with_tree(ds, objs, cfg)
    for m in objs:
        sets = tree.sets[m.name]
        got = [cs for cs in sets if cs.source == "ppf"]
        assert len(got) == 1 and sets[0].source == "ransac" and sets[1] is got[0]
        assert 1 <= len(got[0].poses) <= cfg.ransac_batch
        P = got[0].poses
        assert len(distinct_poses(P, m.mesh.bounding_box.centroid, m.diameter)) == len(P)
        assert res2.stats["trials"][m.name] == 2 * cfg.ransac_trials
    assert min(_errors(gts, models, res2).values()) < 0.1
    with pytest.raises(InputError, match="geometric"):
        EstimatorConfig(method="ransac-tree", geometric="sift").validate()


def test_the_turn_goes_to_the_least_explained_object(stacked):
    """The turn after episode 0 goes to the object whose placement in the incumbent (episode 0's
    answer) costs most (not found: null_cost): its RANSAC draws are two batches', the others'
    one. A model's geometric matches are the same whichever models were matched before it (its
    own generator)."""
    from collections import Counter

    from perch_jax.estimation import problem
    from perch_jax.estimation.geometric_source import GeometricMatches

    ds, gts, models = stacked
    objs = [models[g.obj_id] for g in gts][::-1]  # so that the object of the turn is not the first of the round robin
    names = list(dict.fromkeys(m.name for m in objs))
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, ransac_episodes=2)
    seen = []
    res, tree = _estimate_with_tree(ds, objs, cfg, on_incumbent=seen.append)
    inc = [e for e in seen if e["episode"] == 0][-1]  # the incumbent after episode 0
    n_of = Counter(m.name for m in objs)

    def need(n):  # the dearest edge of the model's objects in the incumbent (not found: null_cost)
        got = [o["cost"] for o in inc["objects"] if o["model"] == n]
        return max(got + [cfg.null_cost] * (n_of[n] - len(got)))

    want = max(names, key=need)
    assert want != names[0]  # plain round robin would give names[0] the turn
    assert res.stats["trials"] == {n: cfg.ransac_trials * (2 if n == want else 1) for n in names}

    fr = problem.prepare(ds.observation(1, 0), objs, cfg, camera_from_table=ds.table(1, 0))
    alone = GeometricMatches(fr, cfg).matches(names[1])[0]
    after = GeometricMatches(fr, cfg)
    after.matches(names[0])
    again = after.matches(names[1])[0]
    assert np.array_equal(alone.model_points, again.model_points) and np.array_equal(alone.scene_points, again.scene_points)


def test_icp_refinement_brings_a_nearby_pose_onto_the_truth(stacked):
    """ransac.icp_refined: the true pose of each object at least half visible, moved by 1.5 cm and
    8 degrees, comes back nearer the truth on average (ADD-S against the generator's pose), at
    least one at half its error, none more than 0.02 d worse; a pose far from any observed surface
    (1 m behind the scene: no pairs) is left where it was."""
    from scipy.spatial.transform import Rotation

    from perch_jax.estimation.ransac import icp_refined
    from perch_jax.scoring.scorer import Scorer

    ds, gts, models = stacked
    obs = ds.observation(1, 0)
    sc = Scorer()
    scene = sc.add_scene(obs, delta=0.005, scoring_width=320)
    T_ct = ds.table(1, 0)  # camera-from-table
    rng = np.random.default_rng(0)
    better, errs = 0, []
    for g in gts:
        if g.visib_fract is not None and g.visib_fract < 0.5:
            continue
        m = models[g.obj_id]
        sc.add_model(m, m.name)
        P = g.pose.copy()
        P[:3, :3] = Rotation.from_rotvec(np.radians(8.0) * (v := rng.normal(size=3)) / np.linalg.norm(v)).as_matrix() @ P[:3, :3]
        P[:3, 3] += 0.015 * (u := rng.normal(size=3)) / np.linalg.norm(u)
        far = P.copy()
        far[2, 3] += 1.0
        out = icp_refined(sc, scene, m.name, np.stack([P, far]), T_ct, m.diameter)
        pts = np.asarray(m.mesh.vertices)
        before, after = (M.adds(pts, Q, g.pose) / m.diameter for Q in (P, out[0]))
        better += after < 0.5 * before
        errs.append((before, after))
        assert np.allclose(out[1], far, atol=1e-9)
    before, after = np.array(errs).T
    # measured on this scene: 0.039 -> 0.030, 0.052 -> 0.010, 0.074 -> 0.080 (a pose can end a little worse)
    assert better >= 1 and after.mean() < 0.8 * before.mean() and np.all(after < before + 0.02), errs


def test_the_tree_keeps_the_cheapest_admitted_candidates_and_the_edge_filter_holds(stacked):
    """RansacTree.add with ``admit``: the kept candidates are, of all poses rendered, the
    ``keep`` cheapest alone among those admitted (brute force: every pose scored and its
    silhouette support computed); and in a run with ``geometric_edge_support`` every PPF
    candidate's silhouette support is at least the threshold."""
    from collections import Counter

    from perch_jax.estimation.ransac_tree import RansacTree
    from perch_jax.estimation.silhouette import support_shares
    from perch_jax.scoring.scorer import Scorer

    ds, gts, models = stacked
    sc = Scorer()
    scene = sc.add_scene(ds.observation(1, 0), delta=0.005, scoring_width=320)
    rng = np.random.default_rng(3)
    cfg = EstimatorConfig(method="ransac-tree")
    g = gts[0]
    m = models[g.obj_id]
    sc.add_model(m, m.name)
    P = np.repeat(g.pose[None], 40, 0)
    P[:, :3, 3] += rng.normal(scale=0.01, size=(40, 3))  # near the truth; half moved to the other objects
    P[20:, :3, 3] = np.array([x.pose[:3, 3] for x in gts[1:]])[np.arange(20) % (len(gts) - 1)] + rng.normal(scale=0.01, size=(20, 3))
    whole = RansacTree(sc, scene, Counter({m.name: 1}), cfg, 1).add(m.name, P, "ppf")
    share = support_shares(sc, whole.cid)
    assert 0 < (share >= 0.6).sum() < 40, share  # the filter decides something here
    want = [i for i in np.argsort(whole.fitness, kind="stable") if share[i] >= 0.6][:5]
    tree = RansacTree(sc, scene, Counter({m.name: 1}), cfg, 1)
    got = tree.add(m.name, P, "ppf", keep=5, admit=lambda cid, i: support_shares(sc, cid)[i] >= 0.6)
    assert np.allclose(got.poses, P[np.sort(want)]) and np.allclose(got.fitness, whole.fitness[np.sort(want)])
    assert tree.add(m.name, P, "ppf", keep=5, admit=lambda cid, i: False) is None and len(tree.sets[m.name]) == 1

    objs = [models[x.obj_id] for x in gts]
    cfg = EstimatorConfig(
        method="ransac-tree", time_limit=None, ransac_episodes=1 + len(objs), geometric_poses=True, geometric_edge_support=0.6
    )
    _, tree = _estimate_with_tree(ds, objs, cfg)
    ppf = [cs for x in objs for cs in tree.sets[x.name] if cs.source == "ppf"]
    assert ppf and all(np.all(support_shares(tree.scorer, cs.cid) >= 0.6) for cs in ppf)
    with pytest.raises(InputError, match="geometric_edge_support"):
        EstimatorConfig(method="ransac-tree", geometric_edge_support=1.5).validate()


@pytest.fixture(scope="module")
def tabletop(tmp_path_factory):
    """Three demo objects resting on the table (the grid set-up's kind of scene)."""
    from perch_jax.data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("tabletop")
    generate(
        root, SynthConfig(scenes=1, objects=(3, 3), clutter=(1, 1), models="demo", seed=3, wall_probability=0.0, width=320, height=240)
    )
    ds = BopDataset(root)
    gts = ds.ground_truth(1, 0)
    return ds, gts, {g.obj_id: ds.load_model(g.obj_id) for g in gts}


def test_grid_candidates_place_an_object_no_correspondence_reaches(tabletop):
    """cfg.grid_candidates: an object given no correspondences has no RANSAC candidate and, with
    the option at its default (off where matches are given), is not found; with the grid set-up's cheapest hypotheses as candidates it is placed within ADD-S
    0.1 d of the generator's truth, its grid batch holds at most 2 x grid_candidates poses
    (cheapest first), and the objects with matches are still found."""
    ds, gts, models = tabletop
    corr = _drawn(ds, gts, models)
    objs = [models[g.obj_id] for g in gts]
    lone = models[gts[0].obj_id].name
    cfg = EstimatorConfig(method="ransac-tree", time_limit=None, ransac_episodes=2, ransac_trials=200)
    without = estimate(ds.observation(1, 0), objs, cfg, correspondences=corr[1:], camera_from_table=ds.table(1, 0))
    assert without.stats["grid_candidates"] == 0  # None (auto): off where correspondences are given
    assert _errors(gts, models, without)[lone] == np.inf and lone in without.stats["not_found"]
    n = 4
    res, tree = _estimate_with_tree(ds, objs, dataclasses.replace(cfg, grid_candidates=n), correspondences=corr[1:])
    err = _errors(gts, models, res)
    assert all(e < 0.1 for e in err.values()), err
    for m in objs:
        grid = [cs for cs in tree.sets[m.name] if cs.source == "grid"]
        assert len(grid) == 1 and 1 <= len(grid[0].poses) <= 2 * n
        assert np.all(np.diff(grid[0].fitness) >= -1e-6)  # the set-up's ranking is the tree's cost alone
    with pytest.raises(InputError, match="grid_candidates"):
        EstimatorConfig(method="ransac-tree", grid_candidates=-1).validate()


def test_successors_that_reach_into_a_placed_object_are_pruned(stacked):
    """RansacTree.batch with the models' solids: given an object placed at its true pose, a
    candidate of a second object moved into it is no successor, one apart from it is as it was
    without the solids. The reference is trimesh's signed distance of each solid's surface
    samples to the other mesh: a candidate more than twice ``collision_tolerance`` inside must be
    pruned, one with no sample inside at all must not."""
    from collections import Counter

    import trimesh

    from perch_jax.estimation import solids
    from perch_jax.estimation.ransac_tree import RansacTree
    from perch_jax.estimation.tree import State
    from perch_jax.scoring.scorer import Scorer

    ds, gts, models = stacked
    sc = Scorer()
    scene = sc.add_scene(ds.observation(1, 0), delta=0.005, scoring_width=320)
    cfg = EstimatorConfig(method="ransac-tree", max_edge_cost=100.0, min_visible=0.0)  # only collisions and 8 pixels prune
    a, b = gts[0], gts[1]
    ma, mb = models[a.obj_id], models[b.obj_id]
    for m in (ma, mb):
        sc.add_model(m, m.name)
    t = np.linspace(0.0, 1.0, 41)  # b moved from its truth (0) to a's centre (1)
    P = np.repeat(b.pose[None], len(t), 0)
    P[:, :3, 3] += t[:, None] * (a.pose[:3, 3] - b.pose[:3, 3])
    solid = {m.name: solids.Solid.of(m.volume, m.radius) for m in (ma, mb)}
    counts = Counter({ma.name: 1, mb.name: 1})
    kept = []
    for s in (None, solid):
        tree = RansacTree(sc, scene, counts, cfg, 1, s)
        tree.add(ma.name, a.pose[None], "given")
        tree.add(mb.name, P, "given")
        assert np.array_equal(tree.sets[mb.name][0].poses, P)  # all kept, in their order
        kept.append(tree.batch(State(((ma.name, 0, 0),)), mb.name, 0)[2])
    pa, _ = sample_surface(ma.mesh, 400, np.random.default_rng(0))
    pb, _ = sample_surface(mb.mesh, 400, np.random.default_rng(1))
    depth = []
    for T in P:
        M_ab = np.linalg.inv(a.pose) @ T  # b's model frame -> a's
        into_a = trimesh.proximity.signed_distance(ma.mesh, pb @ M_ab[:3, :3].T + M_ab[:3, 3]).max()
        M_ba = np.linalg.inv(M_ab)
        into_b = trimesh.proximity.signed_distance(mb.mesh, pa @ M_ba[:3, :3].T + M_ba[:3, 3]).max()
        depth.append(max(into_a, into_b))
    depth = np.array(depth)
    deep, clear = depth > 2 * cfg.collision_tolerance, depth <= 0
    assert (deep & kept[0]).any() and clear.any(), (depth, kept[0])  # the test decides something
    assert not (kept[1] & deep).any(), (depth, kept)
    assert np.array_equal(kept[1][clear], kept[0][clear])
    with pytest.raises(InputError, match="ransac_collisions"):
        EstimatorConfig(method="ransac-tree", ransac_collisions=1).validate()
