"""The estimator end to end on a generated scene, checked against the generator's ground truth.

One small synthetic scene of demo objects (touching, partly hiding each other, Kinect-like noise)
is written once; PERCH, C-PERCH, D2P and the baselines run on it. References are independent of
the estimator: the synthetic truth (ADD-S), an exhaustive enumeration of the Monotone Scene
Generation Tree for the search's bound, and the user-facing errors by field name.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from perch_jax.data import metrics as M
from perch_jax.data.bop import read_results
from perch_jax.data.evaluate import model_points
from perch_jax.errors import InputError
from perch_jax.geometry.camera import Camera


def _correct(ds, gts, models, res) -> dict[int, bool]:
    """obj_id -> ADD-S < 0.1 diameter for every ground-truth object (False when not estimated)."""
    info = ds.models_info()
    by_name = {o.model: o for o in res.objects}
    out = {}
    for g in gts:
        o = by_name.get(models[g.obj_id].name)
        out[g.obj_id] = o is not None and M.adds(model_points(models[g.obj_id]), o.pose, g.pose) < 0.1 * info[g.obj_id].diameter
    return out


def _estimate(scene, on_incumbent=None, **kw):
    from perch_jax import EstimatorConfig, estimate

    ds, gts, models = scene
    cfg = EstimatorConfig(**({"time_limit": 60.0} | kw))  # generous: a cold CI machine compiles first
    return estimate(ds.observation(1, 0), [models[g.obj_id] for g in gts], cfg, on_incumbent=on_incumbent)


@pytest.fixture(scope="module")
def cperch(scene):
    # The default w (10), searched until its bound is proven: 89 expansions, bound 2.84, cost
    # 0.2786, every object found; at w = 5 198 expansions, bound 2.00, cost 0.2787 (2026-12-25).
    return _estimate(scene, method="cperch", time_limit=None)


@pytest.fixture(scope="module")
def budget30(scene):
    """C-PERCH at a budget of 30 expansions and no time limit: the same search on any machine."""
    return _estimate(scene, method="cperch", time_limit=None, max_expansions=30)


def test_cperch_finds_every_object(scene, cperch):
    ds, gts, models = scene
    assert all(g.visib_fract > 0.3 for g in gts)  # the scene the test was written for
    assert min(g.visib_fract for g in gts) < 0.95  # ... in which something is hidden
    ok = _correct(ds, gts, models, cperch)
    assert all(ok.values()), ok
    assert cperch.status == "solved" and 1.0 <= cperch.bound <= 10.0  # proven within the default w (its truth: the enumeration test)
    # the reported poses agree between the camera and table frames
    for o in cperch.objects:
        np.testing.assert_allclose(cperch.camera_from_table @ o.pose_table, o.pose, atol=1e-6)
    # the reconstructed depth explains the observation: few observed points left unexplained
    ex = cperch.explanation  # (the clutter object: its points, and what it hides, stay unexplained)
    assert ex["j_o"] < 0.3 * ex["n_observed"] and ex["j_r"] < 0.2 * ex["n_rendered"]
    assert cperch.depth.shape == cperch.observed.shape


def test_perch_without_clutter_mode(scene):
    ds, gts, models = scene
    res = _estimate(scene, method="perch", time_limit=None, max_expansions=150)  # a budget: the same search on any machine
    assert res.method == "perch"
    assert sum(_correct(ds, gts, models, res).values()) >= len(gts) - 1


def test_greedy_and_bruteforce_icp_baselines(scene):
    ds, gts, models = scene
    for method in ("greedy", "bficp"):
        res = _estimate(scene, method=method)
        assert len(res.objects) + len(res.stats["not_found"]) == len(gts)
        ok = _correct(ds, gts, models, res)
        if method == "greedy":  # the best single-object pose of the most visible object is right
            assert ok[max(gts, key=lambda g: g.visib_fract).obj_id], ok
        else:  # BF-ICP, with no rendering, fits whole models into the cloud: weaker (thesis Sec. 3.6.3);
            # which object it gets right differs between machines (the most visible one on CI, another
            # on an AMD EPYC box of the same kind, 2026-12-17), so only that it gets one
            assert any(ok.values()), ok


def test_d2p_detections_guide_the_search(scene):
    from perch_jax import EstimatorConfig, estimate
    from perch_jax.geometry.render import render_full

    ds, gts, models = scene
    cam, _ = ds.camera(1, 0)
    dets = []
    for g in gts:  # boxes from the truth's silhouettes
        d = render_full(models[g.obj_id].render.meshlets, g.pose[None], cam)[0]
        v, u = np.nonzero(d > 0)
        dets.append({"label": models[g.obj_id].name, "box": (u.min(), v.min(), u.max() + 1, v.max() + 1), "confidence": 0.9})
    # 100 expansions: on this scene the first scene (the dive) already places every object; the
    # heuristics' own behaviour is test_detection_heuristics_point_at_their_model_near_the_detection
    res = _estimate(scene, method="d2p", detections=dets, time_limit=None, max_expansions=100)
    assert all(_correct(ds, gts, models, res).values())
    said = []  # an unknown label fails before the set-up (nothing said: not even the table)
    with pytest.raises(InputError, match="detections.label"):
        estimate(
            ds.observation(1, 0),
            list(models.values()),
            EstimatorConfig(method="d2p", detections=[{"label": "nope", "box": (0, 0, 10, 10)}]),
            progress=said.append,
        )
    assert said == []
    with pytest.raises(InputError, match="detections"):
        _estimate(scene, method="d2p")


def test_alpha_sweep_gives_weighted_particles(scene, budget30):
    """The sweep (0.2, 1.0) does not list cfg.alpha = 0.5: it is searched too, and the answer is
    its (costs of different alphas do not compare), never the cheapest alpha's."""
    res = _estimate(scene, method="cperch", alpha_sweep=(0.2, 1.0), time_limit=None, max_expansions=30)
    # The answer is the default alpha's: the same scene, refined poses included, as a search at
    # alpha = 0.5 alone with the same budget (each alpha has its own budget and refinements).
    alone = budget30
    assert [o.model for o in res.objects] == [o.model for o in alone.objects]
    for a, b in zip(res.objects, alone.objects):
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-9)
    assert res.cost == pytest.approx(alone.cost)
    assert res.particles
    assert sorted(a for p in res.particles for a in p["alphas"]) == [0.2, 0.5, 1.0]
    # weights are prior masses (Eq. 4.7, uniform prior on [0.2, 1]), not shares of the list:
    # 0.2 stands for [0.2, 0.35], 0.5 for [0.35, 0.75], 1.0 for [0.75, 1], over a span of 0.8
    hand = {0.2: 0.15 / 0.8, 0.5: 0.4 / 0.8, 1.0: 0.25 / 0.8}
    for p in res.particles:
        assert p["weight"] == pytest.approx(sum(hand[a] for a in p["alphas"]))
        assert len(p["objects"]) <= len(scene[1])


@pytest.mark.parametrize("variant", ["focal", "unconstrained"])
def test_search_bound_against_exhaustive_tree(scene, variant):
    """Improved MHA* (the default Focal variant, and the unconstrained one whose P-SET is all of
    OPEN) on the real tree (coarse grid, no lazy ICP) vs every goal of the tree enumerated."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.estimator import search
    from perch_jax.estimation.problem import set_up
    from perch_jax.estimation.tree import SceneTree

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts[:2]]
    cfg = EstimatorConfig(
        method="cperch", grid_step=0.08, yaw_step_deg=45, icp=False, time_limit=None, max_edge_cost=1.1, search_variant=variant
    )
    P = SceneTree(set_up(ds.observation(1, 0), objs, cfg))
    P.alpha = cfg.alpha
    P.reuse = False  # the reference scores every successor batch in full
    best, stack, seen = math.inf, [(P.start, 0.0)], 0
    while stack:  # depth-first over every path of the tree
        s, g = stack.pop()
        if P.is_goal(s):
            best = min(best, g)
            continue
        succ = P.successors(s)
        seen += len(succ.states)
        stack += [(c, g + k) for c, k in zip(succ.states, succ.costs)]
    assert seen > 50 and math.isfinite(best)
    P.reuse = True  # the search reuses counts where the parent depth did not change
    for w in (1.0, 3.0):
        P.forget()
        cfg.w = w
        res, _ = search(P, cfg.alpha, None)
        assert res.goal is not None
        assert res.cost <= w * best + 1e-9
        if w == 1.0:
            assert res.cost == pytest.approx(best)


def test_reported_bound_holds_over_the_tree_as_the_last_search_saw_it(scene):
    """With lazy ICP edges (and the re-ordering moves, on by default) the reported bound is over
    the tree whose edges cost their refined value where they were evaluated before the last search
    ended and their grid-pose value elsewhere (Result.bound): checked by enumerating every goal of
    that tree, for single searches and the anytime sequence."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.estimator import search
    from perch_jax.estimation.problem import set_up
    from perch_jax.estimation.tree import SceneTree

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts[:2]]
    base = EstimatorConfig(method="cperch", grid_step=0.08, yaw_step_deg=45, time_limit=None, max_edge_cost=1.1)
    problem = set_up(ds.observation(1, 0), objs, base)  # w and the budget are the search's, not the set-up's
    for w, budget in ((3.0, None), (1.0, None), (3.0, 400)):
        cfg = dataclasses.replace(base, w=w, max_expansions=budget)
        P = SceneTree(dataclasses.replace(problem, cfg=cfg))  # a tree of its own: nothing evaluated yet
        res, runs = search(P, cfg.alpha, None)
        assert res.goal is not None and math.isfinite(res.bound)
        assert P.evaluated  # lazy edges were evaluated, so the two trees differ
        assert any(r["status"] == "reorder" for r in runs)
        last = [r for r in runs if r["status"] != "reorder"][-1]
        seen = {k: P.evaluated[k] for k in list(P.evaluated)[: last["tree_evaluated"]]}
        best, stack = math.inf, [(P.start, 0.0)]
        while stack:
            s, g = stack.pop()
            if P.is_goal(s):
                best = min(best, g)
                continue
            succ = P.successors(s)
            stack += [(c, g + seen.get((s.key, c.gids[-1]), P.batch_terms(s.key, c.gids[-1])[1])) for c in succ.states]
        assert res.cost <= res.bound * best + 1e-9, (w, budget, res.cost, res.bound, best)
        if budget is not None:  # the anytime sequence: w falls, each search no worse than the first
            ws = [r["w"] for r in runs if r["status"] != "reorder"]
            assert len(runs) > 1 and ws == sorted(ws, reverse=True) and ws[0] == 3.0
            assert res.cost <= runs[0]["cost"] + 1e-12


def test_replicates_can_all_be_not_found(scene):
    """States are multisets: two replicates of one model can both take its "not found" placement
    (a set would merge them, and the tree would have no goal through both)."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up
    from perch_jax.estimation.tree import SceneTree, State

    ds, gts, models = scene
    m = models[gts[0].obj_id]
    P = SceneTree(set_up(ds.observation(1, 0), [m, m], EstimatorConfig(grid_step=0.08, yaw_step_deg=45, icp=False)))
    null = P.null_gid[m.name]
    one = State((null,))
    kids = [c for c in P.successors(one).states if c.gids[-1] == null]
    assert len(kids) == 1 and kids[0] != one and P.is_goal(kids[0])


def test_expansion_budget_is_reproducible_and_never_an_error(scene, budget30):
    """max_expansions with no time limit gives the same poses twice (the second run also reports
    its anytime incumbents: each cheaper than the one before, the last the answer); a hypothesis
    budget far below the grid's size is met by keeping the best-supported hypotheses, not by an
    error."""
    a = budget30
    inc = []
    b = _estimate(scene, inc.append, method="cperch", time_limit=None, max_expansions=30)
    assert [o.model for o in a.objects] == [o.model for o in b.objects] and a.cost == b.cost
    for x, y in zip(a.objects, b.objects):
        np.testing.assert_array_equal(x.pose, y.pose)
    assert inc and all(x["cost"] > y["cost"] for x, y in zip(inc, inc[1:])) and all(x["objects"] for x in inc)
    assert inc[-1]["cost"] == pytest.approx(b.cost, abs=1e-9)  # the answer, from the search or the depth-first completion
    assert sorted(o["model"] for o in inc[-1]["objects"]) == sorted(o.model for o in b.objects)
    # each search checks its budget once per round of queues (3 here): it may overshoot by 2
    assert sum(r["expanded"] for r in a.stats["searches"]) <= 30 + 2 * len(a.stats["searches"])
    from perch_jax.estimation.hypotheses import RAISED_SHARE

    small = _estimate(scene, method="greedy", max_hypotheses=300)  # 300 on the table, a quarter more on tops
    # and with keep_planar (the default) beside each the 6-DoF ICP moved its planar pose
    assert small.stats["hypotheses"] <= 2 * 300 * (1 + RAISED_SHARE) and small.objects


def test_within_budget_keeps_the_best_supported():
    from perch_jax.estimation.hypotheses import Grid, _within_budget

    z = np.zeros(6)
    # model a: resting pose 0 (4 cells) and 1 (2 cells, fewer points: a small footprint); model b: 2 cells
    a = Grid(np.array([0, 0, 0, 0, 1, 1]), z, z, z, np.array([5, 1, 9, 3, 2, 1]), z)
    b = Grid(np.zeros(2), z[:2], z[:2], z[:2], np.array([4, 8]), z[:2])
    keep = _within_budget({"a": a, "b": b}, 4)  # 8 hypotheses, 4 allowed: shares 2, 1 and 1
    assert keep["a"].tolist() == [0, 2, 4] and keep["b"].tolist() == [1]
    assert _within_budget({"a": a, "b": b}, 8)["a"].tolist() == list(range(6))


def test_within_budget_gives_raised_hypotheses_a_pool_of_their_own():
    """Hypotheses on observed tops (z > 0) never take the table's places: the table's survivors are
    those of the same grid without tops, and the raised ones keep RAISED_SHARE x budget."""
    from perch_jax.estimation.hypotheses import RAISED_SHARE, Grid, _within_budget

    rng = np.random.default_rng(3)
    n_table, n_top, budget = 400, 300, 100
    rest = rng.integers(0, 3, n_table + n_top)
    support = rng.integers(1, 50, n_table + n_top)
    z = np.r_[np.zeros(n_table), np.full(n_top, 0.05)]
    zero = np.zeros(n_table + n_top)
    both = Grid(rest, zero, zero, zero, support, z)
    table = Grid(*(v[:n_table] for v in both))
    keep = _within_budget({"m": both}, budget)["m"]
    ref = _within_budget({"m": table}, budget)["m"]
    assert keep[keep < n_table].tolist() == ref.tolist()
    up = keep[keep >= n_table]
    assert 0 < len(up) <= RAISED_SHARE * budget
    # within its pool each resting pose keeps its best-supported cells
    for r in np.unique(rest[up]):
        pool = np.arange(n_table, n_table + n_top)[rest[n_table:] == r]
        kept = up[rest[up] == r]
        assert support[kept].min() >= np.sort(support[pool])[::-1][len(kept) - 1]


def _nearest(cand, model, gt_pose, diameter):
    """Index of the hypothesis nearest to gt_pose (ADD-S over model points) and its ADD-S / diameter."""
    pts = model_points(model)[::7]
    d = [M.adds(pts, P, gt_pose) for P in cand["camera"]]
    j = int(np.argmin(d))
    return j, d[j] / diameter


def test_pre_render_keep_caps_each_model_before_rendering(scene):
    """``pre_render_keep`` caps what reaches the 6-DoF ICP and the renderer (per resting pose by
    share, so at most the cap plus one per resting pose, and as many planar poses beside those
    the 6-DoF ICP moved: ``keep_planar``, the default); "auto" cuts only for short time limits
    and the default (None) never; a bad value names the field."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    full = set_up(ds.observation(1, 0), objs, EstimatorConfig(root_keep=None, polish=False))
    cut = set_up(ds.observation(1, 0), objs, EstimatorConfig(root_keep=None, pre_render_keep=60, polish=False))
    for name, c in cut.hyp.cand.items():
        n_rest = len(cut.unique[name].resting)
        assert c["n"] <= 2 * (60 + n_rest) and c["n"] < full.hyp.cand[name]["n"]
    for bad in (0, "some", True):
        with pytest.raises(InputError, match="pre_render_keep"):
            set_up(ds.observation(1, 0), objs, EstimatorConfig(pre_render_keep=bad))
    # the default: no cut; "auto": 4 x root_keep at a time limit of 10 s or less, else no cut
    assert EstimatorConfig(time_limit=10).pre_render_budget is None
    auto = dict(pre_render_keep="auto")
    assert EstimatorConfig(time_limit=10, **auto).pre_render_budget == 4 * EstimatorConfig().root_keep
    assert EstimatorConfig(time_limit=30, **auto).pre_render_budget is None
    assert EstimatorConfig(time_limit=None, **auto).pre_render_budget is None
    assert EstimatorConfig(time_limit=5, root_keep=None, **auto).pre_render_budget is None
    assert EstimatorConfig(time_limit=60, pre_render_keep=70).pre_render_budget == 70


@pytest.mark.parametrize("cull_width", [None, 80])
def test_root_cull_keeps_the_hypotheses_nearest_the_truth(scene, cull_width):
    """With the default ``root_keep`` each model keeps at most 2 x root_keep survivors (and with
    ``keep_planar``, the default, the planar pose of each the 6-DoF ICP moved: 4 x root_keep
    hypotheses at most), all of them hypotheses of the uncut set, and for each ground-truth object (the partly hidden ones
    included) one within ADD-S 0.1 d survives, also when the cull renders and scores at half the
    width (``cull_width`` 80). (Here the only right hypotheses of the most hidden object rank
    about 200th alone, cost 1.4 at the grid pose: the search's lazy ICP makes them good; a
    root_keep of 15 loses them.) The polish after the cull is off here: it moves poses after the
    cull (tested on its own below), and on this scene it trades the most hidden object's nearest
    hypothesis, ADD-S 0.09 d, for a cheaper one 0.104 d away."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    info = ds.models_info()
    full = set_up(ds.observation(1, 0), objs, EstimatorConfig(root_keep=None, polish=False))
    cut = set_up(ds.observation(1, 0), objs, EstimatorConfig(cull_width=cull_width, polish=False))
    k = EstimatorConfig().root_keep
    assert sum(c["n"] for c in full.hyp.cand.values()) > 3 * 2 * k  # the cut is not vacuous
    for g in gts:
        name = models[g.obj_id].name
        a, b = full.hyp.cand[name], cut.hyp.cand[name]
        assert b["n"] <= min(a["n"], 2 * 2 * k) and (b["n"] < a["n"] or a["n"] <= k)
        same = np.abs(b["camera"][:, None] - a["camera"][None]).max(axis=(2, 3)) < 1e-5  # (kept, all); float32 ICP in other batches
        assert same.any(1).all()
        _, err = _nearest(a, models[g.obj_id], g.pose, info[g.obj_id].diameter)
        _, err_kept = _nearest(b, models[g.obj_id], g.pose, info[g.obj_id].diameter)
        assert err < 0.1 and err_kept < 0.1, (name, err, err_kept)  # a right hypothesis exists, and one survives the cut


@pytest.mark.parametrize("search_width, cull_width", [(320, None), (None, 80), (320, 80)])
def test_search_width_scores_the_survivors_at_the_finer_resolution(scene, search_width, cull_width):
    """With ``search_width`` the search's scene is the finer one, with ``cull_width`` the cull's
    the coarser one; either way the survivors' renders in the search's scene count what fresh
    renders at that resolution do."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up
    from perch_jax.scoring.scorer import ScoreRequest

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    p = set_up(ds.observation(1, 0), objs, EstimatorConfig(root_keep=10, search_width=search_width, cull_width=cull_width))
    width = search_width or 160
    assert p.cam.width == width and p.scorer.scoring_camera(p.scene).width == width
    for name, c in p.hyp.cand.items():
        got = p.scorer.score_candidates(c["cid"], (), clutter=True).counts
        ref = p.scorer.score(ScoreRequest(p.scene, name, c["camera"], clutter=True)).counts
        for k in got:
            assert np.array_equal(got[k], ref[k]), (name, k)
    with pytest.raises(InputError, match="search_width"):
        set_up(ds.observation(1, 0), objs, EstimatorConfig(search_width=7))


def test_auto_search_width_is_finer_for_smaller_objects(demo_models):
    """search_width "auto": the further the objects (the smaller in the image), the finer the
    search's image, capped at 640 and the image width. The pixel count it goes by is an estimate
    (the mean face of the model's bounding box): the smallest model rendered at that depth covers
    at least half of MIN_OBJECT_PIXELS at the chosen width, and at half that width (where the
    estimate said too few) fewer than twice MIN_OBJECT_PIXELS."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import MIN_OBJECT_PIXELS, auto_search_width
    from perch_jax.geometry.render import render_full
    from perch_jax.scene.observation import scoring_factor

    cam = Camera(600.0, 600.0, 319.5, 239.5, 640, 480)
    models = list(demo_models.values())
    small = min(models, key=lambda m: np.prod(m.mesh.extents))
    widths = []
    for z in (0.4, 0.8, 1.6, 3.2, 6.4):
        w = auto_search_width(cam, models, np.full((480, 640), z), 160)
        widths.append(w)
        T = small.resting.transforms[0].copy()
        T[:3, 3] += [0, 0, z]
        pixels = lambda width, T=T: int(
            (render_full(small.render.meshlets, T[None], cam.downsampled(scoring_factor(cam, width)))[0] > 0).sum()
        )
        if w < 640:
            assert pixels(w) >= MIN_OBJECT_PIXELS / 2, (z, w)
        if w > 160:
            assert pixels(w // 2) < 2 * MIN_OBJECT_PIXELS, (z, w)
    assert widths == sorted(widths) and widths[0] == 160 and widths[-1] == 640, widths
    assert auto_search_width(Camera(600.0, 600.0, 159.5, 119.5, 320, 240), models, np.full((240, 320), 6.4), 160) == 320
    EstimatorConfig(search_width="auto").validate()
    with pytest.raises(InputError, match="search_width"):
        EstimatorConfig(search_width="fine").validate()


def test_no_successor_is_a_hidden_guess(scene, demo_models, camera):
    """Placements that show under ``min_visible`` of themselves unhidden are not successors (their
    object is "not found" instead). Why it matters: behind an observed wall, a placement hidden
    entirely costs alpha (0.5) under the normalised C-PERCH cost, less than "not found" (1.0)."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up
    from perch_jax.estimation.tree import SceneTree
    from perch_jax.scene.observation import make_observation
    from perch_jax.scene.table import camera_poses, look_at_table
    from perch_jax.scoring.scorer import Scorer, ScoreRequest, edge_cost

    cfg = EstimatorConfig(root_keep=None)
    s = Scorer()
    s.add_model(demo_models["bowl"])
    wall = s.add_scene(make_observation(np.full((camera.height, camera.width), 0.5), camera))
    behind = camera_poses(look_at_table(0.8, 50.0), demo_models["bowl"].resting.transforms, 0, 0.0, 0.0, 0.0)
    k = s.score(ScoreRequest(wall, "bowl", behind, clutter=True)).counts
    assert k["n_visible"][0] > 100 and k["n_r"][0] == 0
    hidden = edge_cost(k, alpha=cfg.alpha, normalize=True)[0]
    assert hidden == pytest.approx(cfg.alpha) and hidden < cfg.null_cost

    ds, gts, models = scene
    tree = SceneTree(set_up(ds.observation(1, 0), [models[g.obj_id] for g in gts], cfg))
    kept = {ch.gids[-1] for ch in tree.successors(tree.start).states}
    unseen = 0
    for name, c in tree.cand.items():
        k = tree.batches[()].counts[name]
        seen = k["n_r"] >= np.maximum(8, cfg.min_visible * k["n_drawn"])
        for i in np.flatnonzero(~seen):
            assert c["base"] + i not in kept
            unseen += bool(k["n_visible"][i] >= 8)
    assert unseen > 0  # mostly hidden candidates exist here (the old rule, on n_visible, kept them)
    assert all(tree.null_gid[n] in kept for n in tree.cand)  # "not found" stays open for every model


@pytest.fixture(scope="module")
def tree0(scene):
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up
    from perch_jax.estimation.tree import SceneTree

    ds, gts, models = scene
    return SceneTree(set_up(ds.observation(1, 0), [models[g.obj_id] for g in gts], EstimatorConfig()))


def test_lazy_edges_keep_the_cheaper_of_grid_and_refined_pose(tree0):
    """evaluate() refines a successor's new object by ICP and keeps the cheaper pose: its value is
    never above the grid cost, a kept refinement costs exactly what scoring its pose afresh gives,
    and a second call scores nothing (memoised)."""
    from perch_jax.scoring.scorer import ScoreRequest

    t = tree0
    succ = t.successors(t.start)
    order = [j for j in np.argsort(succ.costs, kind="stable") if succ.lazy[j]][:12]
    refined = 0
    for j in order:
        child = succ.states[j]
        c = t.evaluate(t.start, child)
        assert c <= succ.costs[j] + 1e-12
        key = ((), child.gids[-1])
        if key in t.refined:
            refined += 1
            name = t.gid_of[child.gids[-1]][0]
            k = t.scorer.score(ScoreRequest(t.scene, name, (t.problem.T_ct @ t.refined[key])[None], clutter=True)).counts
            assert c == pytest.approx(float(t.edge_costs({kk: np.asarray(v) for kk, v in k.items()}, None)[0]))
            assert c < succ.costs[j]
        else:
            assert c == succ.costs[j]
    assert refined > 0
    n = t.hypotheses_scored
    for j in order:
        t.evaluate(t.start, succ.states[j])
    assert t.hypotheses_scored == n


def test_h_overlap_is_the_share_of_observed_points_left(tree0):
    """h_overlap = 1 - (observed points explained by the placed objects) / |I|, with each object's
    n_o as scoring it afresh gives."""
    from perch_jax.estimation import heuristics
    from perch_jax.scoring.scorer import ScoreRequest

    t = tree0
    assert heuristics.h_overlap(t, t.start) == 1.0
    succ = t.successors(t.start)
    for j in np.argsort(succ.costs, kind="stable")[:5]:
        child = succ.states[j]
        name, i = t.gid_of[child.gids[-1]]
        if i < 0:
            assert heuristics.h_overlap(t, child) == 1.0
            continue
        pose = t.placement((), child.gids[-1])[1]
        n_o = int(t.scorer.score(ScoreRequest(t.scene, name, pose[None], clutter=True)).counts["n_o"][0])
        assert n_o > 0
        assert heuristics.h_overlap(t, child) == pytest.approx(1 - n_o / t.n_obs)
    # two objects deep: the second's n_o is scored given the first (its parent)
    first = next(succ.states[j] for j in np.argsort(succ.costs, kind="stable") if t.gid_of[succ.states[j].gids[-1]][1] >= 0)
    name1, _ = t.gid_of[first.gids[-1]]
    pose1 = t.placement((), first.gids[-1])[1]
    n_o1 = int(t.scorer.score(ScoreRequest(t.scene, name1, pose1[None], clutter=True)).counts["n_o"][0])
    succ2 = t.successors(first)
    checked = 0
    for j in np.argsort(succ2.costs, kind="stable"):
        child = succ2.states[j]
        name, i = t.gid_of[child.gids[-1]]
        if i < 0:
            continue
        pose = t.placement(first.key, child.gids[-1])[1]
        req = ScoreRequest(t.scene, name, pose[None], parent=t.placements(first), clutter=True)
        n_o2 = int(t.scorer.score(req).counts["n_o"][0])
        assert heuristics.h_overlap(t, child) == pytest.approx(1 - (n_o1 + n_o2) / t.n_obs)
        checked += 1
        if checked == 3:
            break
    assert checked == 3


def test_detection_heuristics_point_at_their_model_near_the_detection(scene, tree0):
    """One heuristic per detection at or above the threshold: 0 for a state whose last object is
    the detection's model within detection_radius of the detected points, the 1-norm distance
    farther away, infinite for other models and the root."""
    import dataclasses

    from perch_jax.estimation import heuristics
    from perch_jax.geometry.render import render_full

    ds, gts, models = scene
    cam, _ = ds.camera(1, 0)
    dets = []
    for g in gts:
        d = render_full(models[g.obj_id].render.meshlets, g.pose[None], cam)[0]
        v, u = np.nonzero(d > 0)
        dets.append({"label": models[g.obj_id].name, "box": (u.min(), v.min(), u.max() + 1, v.max() + 1), "confidence": 0.9})
    weak = dict(dets[0], confidence=0.1)  # below detection_threshold (0.2): no heuristic
    t = tree0
    saved = t.cfg
    t.cfg = dataclasses.replace(saved, method="d2p", detections=dets + [weak])
    try:
        hs = heuristics.detection_heuristics(t)
    finally:
        t.cfg = saved
    assert len(hs) == len(dets)
    succ = t.successors(t.start)
    for det, h in zip(dets, hs):
        assert h(t.start) == math.inf
        vals = np.array([h(c) for c in succ.states])
        mine = np.array([t.gid_of[c.gids[-1]][0] == det["label"] and t.gid_of[c.gids[-1]][1] >= 0 for c in succ.states])
        assert np.all(np.isinf(vals[~mine])) and np.all(np.isfinite(vals[mine]))
        assert (vals[mine] == 0).any() and (vals[mine] > saved.detection_radius).any()


def test_depth_first_completion_is_a_whole_scene_at_its_edge_costs(tree0):
    """The fallback (dive) places every object (or declares it not found), and its cost is the sum
    of its path's edge costs as the tree stands."""
    from perch_jax.estimation.estimator import dive
    from perch_jax.estimation.keys import key_of

    t = tree0
    gids, cost = dive(t, t.cfg.alpha)
    assert len(gids) == t.K
    assert cost == pytest.approx(sum(t.edge_cost(key_of(gids[:k]), g) for k, g in enumerate(gids)))


def test_memoised_counts_equal_full_rescoring(scene):
    """Reusing a parent's counts where the new object cannot have changed them (SceneTree.reuse) gives
    exactly the counts of scoring every successor against the composed parent depth, in fewer
    kernel evaluations; the search then takes the same path."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.estimator import search
    from perch_jax.estimation.problem import set_up
    from perch_jax.estimation.tree import SceneTree

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    for method in ("cperch", "perch"):
        cfg = EstimatorConfig(method=method, time_limit=None, max_expansions=12)
        P = SceneTree(set_up(ds.observation(1, 0), objs, cfg))
        runs = []
        for reuse in (False, True):
            P.forget()
            P.reuse = reuse
            runs.append((search(P, cfg.alpha, None)[0], P.batches, P.hypotheses_scored))
        (a, full, n_full), (b, memo, n_memo) = runs
        assert a.cost == b.cost and a.path == b.path and a.stats.expanded == b.stats.expanded
        assert n_memo < n_full
        assert full.keys() == memo.keys() and len(full) > 3
        for key, fb in full.items():
            mb = memo[key]
            for name in fb.counts:
                np.testing.assert_array_equal(fb.colliding[name], mb.colliding[name])
                free = ~fb.colliding[name]  # colliding candidates are never scored
                for term in fb.counts[name]:
                    np.testing.assert_array_equal(
                        fb.counts[name][term][free], mb.counts[name][term][free], err_msg=f"{method} {name} {term}"
                    )


def test_estimate_rejects_bad_input(scene):
    from perch_jax import EstimatorConfig, estimate

    ds, gts, models = scene
    obs = ds.observation(1, 0)
    with pytest.raises(InputError, match="objects"):
        estimate(obs, [], EstimatorConfig())
    with pytest.raises(InputError, match="objects"):
        estimate(obs, ["not a model"], EstimatorConfig())
    for field, kw in [
        ("method", {"method": "magic"}),
        ("w", {"w": 0.5}),
        ("grid_step", {"grid_step": 5.0}),
        ("time_limit", {"time_limit": -1}),
        ("search_variant", {"search_variant": "greedy"}),
        ("seed", {"seed": -1}),  # was numpy's own ValueError
        ("max_expansions", {"max_expansions": True}),
        ("geometric_matches", {"geometric_matches": 2}),
        ("alpha", {"alpha": -0.1}),
        ("null_cost", {"null_cost": -1.0}),  # a negative edge would break the searches and the moves' pruning
        ("null_cost", {"null_cost": float("nan")}),
    ]:
        with pytest.raises(InputError, match=field):
            estimate(obs, [models[gts[0].obj_id]], EstimatorConfig(**kw))


def test_estimate_cli_writes_bop_results(scene, tmp_path, capsys):
    from perch_jax.cli import main

    ds, gts, models = scene
    ids = ",".join(str(g.obj_id) for g in gts)
    out = tmp_path / "r.csv"
    rc = main(
        ["estimate", "--bop", str(ds.root), "--scene-id", "1", "--im-id", "0", "--obj-ids", ids, "--out", str(out), "--method", "greedy"]
    )
    assert rc == 0
    est = read_results(out)
    assert {e.obj_id for e in est} <= {g.obj_id for g in gts} and len(est) >= 2
    assert "hypotheses rendered" in capsys.readouterr().err  # progress on stderr
    # the table given by hand (the generator's truth) or an up hint: the same objects are found
    import json

    T = ds.table(1, 0)
    given = tmp_path / "T.json"
    given.write_text(json.dumps(T.tolist()))
    flipped = tmp_path / "flipped.json"  # +z pointing away from the camera
    flipped.write_text(json.dumps((T @ np.diag([1.0, -1.0, -1.0, 1.0])).tolist()))
    for extra in (["--camera-from-table", str(given)], ["--up=" + ",".join(str(v) for v in T[:3, 2])]):
        out2 = tmp_path / "r2.csv"
        rc = main(
            [
                "estimate",
                "--bop",
                str(ds.root),
                "--scene-id",
                "1",
                "--im-id",
                "0",
                "--obj-ids",
                ids,
                "--out",
                str(out2),
                "--method",
                "greedy",
                *extra,
            ]
        )
        assert rc == 0, extra
        assert {e.obj_id for e in read_results(out2)} == {e.obj_id for e in est}
    capsys.readouterr()
    # bad input: clear errors naming the field, exit status 2, no output written
    bad = tmp_path / "bad.csv"
    for argv, field in [
        (["--scene-id", "9", "--im-id", "0"], "scene"),
        (["--scene-id", "1", "--im-id", "7"], "im_id"),
        (["--scene-id", "1", "--im-id", "0", "--obj-ids", "1,x"], "obj_ids"),
        (["--scene-id", "1", "--im-id", "0", "--obj-ids", "99"], "obj"),
        (["--scene-id", "1", "--im-id", "0", "--mask", str(tmp_path / "none.png")], "mask"),
        (["--scene-id", "1", "--im-id", "0", "--up", "0,-1"], "up"),
        (["--scene-id", "1", "--im-id", "0", "--up", "0,0,0"], "up"),
        (["--scene-id", "1", "--im-id", "0", "--camera-from-table", str(tmp_path / "none.json")], "camera_from_table"),
        (["--scene-id", "1", "--im-id", "0", "--camera-from-table", str(flipped)], "camera_from_table"),
        (["--scene-id", "1", "--im-id", "0", "--max-expansions", "0"], "max_expansions"),
    ]:
        rc = main(["estimate", "--bop", str(ds.root), *argv, "--out", str(bad)])
        err = capsys.readouterr().err
        assert rc == 2 and field in err, (argv, err)
        assert not bad.exists()


def test_tops_find_horizontal_surfaces_not_vertical_faces():
    """tops(): a cell over a flat top at 4 cm reports 4 cm; a cell seeing only a vertical face
    (points spread over 0-12 cm) and a cell with points on the table only report none."""
    from perch_jax.estimation.tops import tops

    rng = np.random.default_rng(0)
    flat = np.c_[rng.uniform(-0.02, 0.02, (200, 2)), 0.04 + rng.normal(0, 0.001, 200)]
    face = np.c_[np.full(200, 0.3), rng.uniform(-0.02, 0.02, 200), rng.uniform(0.0, 0.12, 200)]
    table = np.c_[rng.uniform(0.58, 0.62, (200, 2)), np.zeros(200)]
    got = tops(np.concatenate([flat, face, table]), np.array([[0.0, 0.0], [0.3, 0.0], [0.6, 0.6]]), 0.03)
    assert got[0] == pytest.approx(0.04, abs=0.002) and np.isnan(got[1]) and np.isnan(got[2])


def test_stack_on_tops_adds_raised_hypotheses(scene):
    """With ``stack_on_tops`` some hypotheses rest on observed tops (their lowest point well above
    the table); without it none do."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.hypotheses import z_ranges
    from perch_jax.estimation.problem import set_up

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    on = set_up(ds.observation(1, 0), objs, EstimatorConfig(stack_on_tops=True, root_keep=None, polish=False))
    off = set_up(ds.observation(1, 0), objs, EstimatorConfig(stack_on_tops=False, root_keep=None, polish=False))
    lift = EstimatorConfig().max_lift
    raised = sum(int((z_ranges(on.unique[n], c["table"])[:, 0] > lift + 0.005).sum()) for n, c in on.hyp.cand.items())
    assert raised > 0
    for name, c in off.hyp.cand.items():
        assert np.all(z_ranges(off.unique[name], c["table"])[:, 0] <= lift + 0.005)  # all on the table


def test_raised_hypotheses_have_their_own_places_in_the_root_cull(scene):
    """With ``stack_on_tops`` the hypotheses resting on observed tops compete among themselves for
    their own places in the root cull (RAISED_SHARE x root_keep per ranking): the survivors
    resting on the table are exactly those of the same cull without ``stack_on_tops``."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.hypotheses import RAISED_SHARE
    from perch_jax.estimation.problem import set_up

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    k = 10
    on = set_up(ds.observation(1, 0), objs, EstimatorConfig(stack_on_tops=True, root_keep=k, polish=False))
    off = set_up(ds.observation(1, 0), objs, EstimatorConfig(stack_on_tops=False, root_keep=k, polish=False))

    def poses(c, sel):
        return sorted(tuple(np.round(c["table"][i, :3, :].reshape(-1), 6)) for i in np.flatnonzero(sel))

    n_raised = 0
    for name, c in on.hyp.cand.items():
        on_table = c["z"] == 0
        ref = off.hyp.cand[name]
        assert poses(c, on_table) == poses(ref, np.ones(ref["n"], bool)), name
        assert (~on_table).sum() <= 2 * round(RAISED_SHARE * k)
        n_raised += int((~on_table).sum())
    assert n_raised > 0


def test_polish_never_raises_a_survivors_cost_and_reaches_what_the_set_up_icp_cannot(scene):
    """The polish after the root cull (``polish``, on by default) keeps, per survivor, the cheaper
    of its pose and its polished pose: each model's survivors cost no more, sorted, than without
    it, and some cost less. Its wider 6-DoF ICP brings a pose 14 degrees and 2.5 cm off the truth
    (ADD-S 0.095 d) within 0.05 d, where the set-up's own 6-DoF ICP (a quarter of a grid and a yaw
    step) cannot. A polished pose rests within ``max_lift`` of the table or of the top it rests on."""
    from scipy.spatial.transform import Rotation

    from perch_jax.estimation import hypotheses as H
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up
    from perch_jax.scoring.requests import edge_cost

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    info = ds.models_info()
    on = set_up(ds.observation(1, 0), objs, EstimatorConfig())
    off = set_up(ds.observation(1, 0), objs, EstimatorConfig(polish=False))

    def costs(p, name):
        k = p.scorer.score_candidates(p.hyp.cand[name]["cid"], (), clutter=True).counts
        return np.sort(np.where(p.cfg.shown(k), edge_cost(k, alpha=p.cfg.alpha, normalize=True), np.inf))

    lower = 0
    for name in on.hyp.cand:
        a, b = costs(on, name), costs(off, name)
        assert len(a) == len(b) and np.all(a <= b + 1e-9), name
        lower += int((a < b - 1e-9).sum())
    assert lower > 0

    def lowest(p, name):  # the largest |lowest point - what it rests on| of a model's survivors (the table or a top)
        c = p.hyp.cand[name]
        return np.abs(H.z_ranges(p.unique[name], c["table"])[:, 0] - c["z"]).max()

    for name in on.hyp.cand:  # the polished poses rest within max_lift (the set-up ICP's may tilt further)
        assert lowest(on, name) <= max(lowest(off, name), on.cfg.max_lift) + 1e-6, name
    # one object, its true pose turned 14 degrees about the table normal and moved 2.5 cm
    g = max(gts, key=lambda g: info[g.obj_id].diameter)
    name, cfg = models[g.obj_id].name, on.cfg
    Tt = on.T_tc @ g.pose
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_euler("z", 14, degrees=True).as_matrix()
    Tw = Tt.copy()
    Tw[:3, :3] = turn[:3, :3] @ Tt[:3, :3]
    Tw[:2, 3] += [0.025, 0.0]
    X, Y, A = Tw[None, 0, 3], Tw[None, 1, 3], np.zeros(1)
    pts = model_points(models[g.obj_id])
    err = lambda T: M.adds(pts, on.T_ct @ T, g.pose) / info[g.obj_id].diameter  # noqa: E731
    near, *_ = H._lift(on.scorer, on.scene, name, cfg, on.T_ct, Tw[None], X, Y, A)
    far, *_ = H._lift(on.scorer, on.scene, name, cfg, on.T_ct, Tw[None], X, Y, A, reach=H.POLISH_REACH,
                      tilt_reach=H.POLISH_TILT, iterations=H.POLISH_ITERATIONS, samples=H.POLISH_SAMPLES)  # fmt: skip
    assert err(Tw) > 0.09 and err(near[0]) > 0.1 and err(far[0]) < 0.05, (err(Tw), err(near[0]), err(far[0]))


def test_the_set_up_6dof_icp_adds_its_moves_beside_the_planar_poses(scene):
    """With ``keep_planar`` the set-up's local 6-DoF ICP (``max_lift``, ``max_tilt_deg``) replaces
    no hypothesis: with no root cull and no polish, every hypothesis of the planar-only set-up
    (both 0) is one of the keep_planar set-up's (its table pose within 1e-9), and its others are
    the moves, one per moved hypothesis at most (some there are). Without it the moves replace."""
    from scipy.spatial import cKDTree

    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.problem import set_up

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    kw = dict(root_keep=None, polish=False, stack_on_tops=False)
    planar = set_up(ds.observation(1, 0), objs, EstimatorConfig(max_lift=0.0, max_tilt_deg=0.0, **kw))
    both = set_up(ds.observation(1, 0), objs, EstimatorConfig(**kw))  # keep_planar: auto, on for C-PERCH
    moves = set_up(ds.observation(1, 0), objs, EstimatorConfig(keep_planar=False, **kw))
    added = 0
    for name, c in planar.hyp.cand.items():
        P, B = c["table"].reshape(-1, 16), both.hyp.cand[name]["table"].reshape(-1, 16)
        assert cKDTree(B).query(P)[0].max() < 1e-9, name
        n_extra = int((cKDTree(P).query(B)[0] > 1e-9).sum())
        assert len(B) == len(P) + n_extra and n_extra <= len(P), name
        assert len(moves.hyp.cand[name]["table"]) == len(P), name
        added += n_extra
    assert added > 0
    # None (auto, the default): on for the grid methods, off for RANSAC-Tree's grid candidates
    from perch_jax.estimation.config import keeps_planar

    assert keeps_planar(EstimatorConfig()) and keeps_planar(EstimatorConfig(method="greedy"))
    assert not keeps_planar(EstimatorConfig(method="ransac-tree")) and keeps_planar(EstimatorConfig(method="ransac-tree", keep_planar=True))
    with pytest.raises(InputError, match="keep_planar"):
        EstimatorConfig(keep_planar="yes").validate()


def test_the_polish_is_skipped_for_time_and_said(scene):
    """A set-up past its deadline skips the polish of the models still to come and says which
    (``hyp.unpolished``, ``stats["unpolished"]``): with a deadline already passed every model's,
    and its hypotheses are exactly those of a set-up with no polish (which differ from the
    polished ones); with none (RANSAC-Tree's grid candidates) no model's. The deadline
    (config.setup_deadline) is SETUP_SHARE of a time limit above SHORT_TIME_LIMIT, none at or
    below it, so a 0.2-s estimate polishes every model (and answers with its first scene)."""
    import time

    from perch_jax.estimation.config import SETUP_SHARE, SHORT_TIME_LIMIT, EstimatorConfig, setup_deadline
    from perch_jax.estimation.problem import build, prepare, set_up

    assert setup_deadline(5.0, EstimatorConfig(time_limit=60.0)) == 5.0 + SETUP_SHARE * 60.0
    assert setup_deadline(5.0, EstimatorConfig(time_limit=SHORT_TIME_LIMIT)) is None
    assert setup_deadline(5.0, EstimatorConfig(time_limit=None)) is None
    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts]
    names = sorted({m.name for m in objs})
    kw = dict(stack_on_tops=False)
    cfg = EstimatorConfig(time_limit=60.0, **kw)
    rushed = build(prepare(ds.observation(1, 0), objs, cfg), cfg, setup_end=time.perf_counter())
    assert sorted(rushed.hyp.unpolished) == names
    unpolished = set_up(ds.observation(1, 0), objs, EstimatorConfig(time_limit=None, polish=False, **kw))
    assert unpolished.hyp.unpolished == ()
    for name in names:
        a, b = rushed.hyp.cand[name]["camera"], unpolished.hyp.cand[name]["camera"]
        assert a.shape == b.shape and np.allclose(a, b, atol=1e-6), name
    full = build(prepare(ds.observation(1, 0), objs, cfg), cfg, setup_end=None)
    assert full.hyp.unpolished == ()
    # and the polish does move poses here, so the equality above is the skip, not a no-op
    moved = [n for n in names if not np.allclose(full.hyp.cand[n]["camera"], unpolished.hyp.cand[n]["camera"], atol=1e-6)]
    assert moved
    res = _estimate(scene, time_limit=0.2, **kw)
    assert res.stats["unpolished"] == []
    # the set-up alone passed the limit: the first scene (a dive, then the moves) is the answer,
    # and the search after it got no time (not one expansion)
    runs = res.stats["searches"]
    assert [r["status"] for r in runs] == ["dive", "reorder", "time_limit"] and runs[2]["expanded"] == 0
    assert res.status == "fallback" and res.cost == pytest.approx(min(r["cost"] for r in runs[:2]))
