"""The estimator end to end on a generated scene, checked against the generator's ground truth.

One small synthetic scene of demo objects (touching, partly hiding each other, Kinect-like noise)
is written once; PERCH, C-PERCH, D2P and the baselines run on it. References are independent of
the estimator: the synthetic truth (ADD-S), an exhaustive enumeration of the Monotone Scene
Generation Tree for the search's bound, and the user-facing errors by field name.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from perch_jax.data import metrics as M
from perch_jax.data.bop import BopDataset, read_results
from perch_jax.data.evaluate import model_points
from perch_jax.errors import InputError


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    from perch_jax.data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("estimate-scene")
    generate(root, SynthConfig(scenes=1, objects=(3, 3), clutter=(1, 1), models="demo", seed=3, wall_probability=0.0))
    ds = BopDataset(root)
    gts = ds.ground_truth(1, 0)
    models = {g.obj_id: ds.load_model(g.obj_id) for g in gts}
    return ds, gts, models


def _correct(ds, gts, models, res) -> dict[int, bool]:
    """obj_id -> ADD-S < 0.1 diameter for every ground-truth object (False when not estimated)."""
    info = ds.models_info()
    by_name = {o.model: o for o in res.objects}
    out = {}
    for g in gts:
        o = by_name.get(models[g.obj_id].name)
        out[g.obj_id] = o is not None and M.adds(model_points(models[g.obj_id]), o.pose, g.pose) < 0.1 * info[g.obj_id].diameter
    return out


def _estimate(scene, **kw):
    from perch_jax import EstimatorConfig, estimate

    ds, gts, models = scene
    cfg = EstimatorConfig(**({"time_limit": 60.0} | kw))  # generous: a cold CI machine compiles first
    return estimate(ds.observation(1, 0), [models[g.obj_id] for g in gts], cfg)


@pytest.fixture(scope="module")
def cperch(scene):
    # Search until the bound is proven (w = 2, the default; at w = 3 the first scene within the
    # bound here misplaces the mug: total cost 1.04 against 0.45 for the truth-like scene).
    return _estimate(scene, method="cperch", time_limit=None, w=2.0)


def test_cperch_finds_every_object(scene, cperch):
    ds, gts, models = scene
    assert all(g.visib_fract > 0.3 for g in gts)  # the scene the test was written for
    assert min(g.visib_fract for g in gts) < 0.95  # ... in which something is hidden
    ok = _correct(ds, gts, models, cperch)
    assert all(ok.values()), ok
    assert cperch.status == "solved" and cperch.bound == 2.0
    # the reported poses agree between the camera and table frames
    for o in cperch.objects:
        np.testing.assert_allclose(cperch.camera_from_table @ o.pose_table, o.pose, atol=1e-6)
    # the reconstructed depth explains the observation: few observed points left unexplained
    ex = cperch.explanation  # (the clutter object: its points, and what it hides, stay unexplained)
    assert ex["j_o"] < 0.3 * ex["n_observed"] and ex["j_r"] < 0.2 * ex["n_rendered"]
    assert cperch.depth.shape == cperch.observed.shape


def test_perch_without_clutter_mode(scene):
    ds, gts, models = scene
    res = _estimate(scene, method="perch")
    assert res.method == "perch"
    assert sum(_correct(ds, gts, models, res).values()) >= len(gts) - 1


def test_greedy_and_bruteforce_icp_baselines(scene):
    ds, gts, models = scene
    for method in ("greedy", "bficp"):
        res = _estimate(scene, method=method)
        assert len(res.objects) + len(res.stats["not_found"]) == len(gts)
        # both localise the most visible object
        best = max(gts, key=lambda g: g.visib_fract)
        assert _correct(ds, gts, models, res)[best.obj_id], method


def test_d2p_detections_guide_the_search(scene):
    from perch_jax.geometry.render import render_full

    ds, gts, models = scene
    cam, _ = ds.camera(1, 0)
    dets = []
    for g in gts:  # boxes from the truth's silhouettes
        d = render_full(models[g.obj_id].render.meshlets, g.pose[None], cam)[0]
        v, u = np.nonzero(d > 0)
        dets.append({"label": models[g.obj_id].name, "box": (u.min(), v.min(), u.max() + 1, v.max() + 1), "confidence": 0.9})
    res = _estimate(scene, method="d2p", detections=dets)
    assert all(_correct(ds, gts, models, res).values())
    with pytest.raises(InputError, match="detections.label"):
        _estimate(scene, method="d2p", detections=[{"label": "nope", "box": (0, 0, 10, 10)}])
    with pytest.raises(InputError, match="detections"):
        _estimate(scene, method="d2p")


def test_alpha_sweep_gives_weighted_particles(scene, cperch):
    res = _estimate(scene, method="cperch", alpha_sweep=(0.2, 0.5, 1.0), time_limit=None, w=2.0)
    # The answer is the default alpha's: the same scene, refined poses included, as a search at
    # alpha = 0.5 alone (each alpha keeps its own refinements).
    assert [o.model for o in res.objects] == [o.model for o in cperch.objects]
    for a, b in zip(res.objects, cperch.objects):
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-9)
    assert res.cost == pytest.approx(cperch.cost)
    assert res.particles
    assert math.isclose(sum(p["weight"] for p in res.particles), 1.0)
    assert sorted(a for p in res.particles for a in p["alphas"]) == [0.2, 0.5, 1.0]
    for p in res.particles:
        assert 0 < p["weight"] <= 1 and len(p["objects"]) <= len(scene[1])


def test_search_bound_against_exhaustive_tree(scene):
    """Focal-MHA* on the real tree (coarse grid, no lazy ICP) vs every goal of the tree enumerated."""
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.estimator import search
    from perch_jax.estimation.problem import set_up
    from perch_jax.estimation.tree import SceneTree

    ds, gts, models = scene
    objs = [models[g.obj_id] for g in gts[:2]]
    cfg = EstimatorConfig(method="cperch", grid_step=0.08, yaw_step_deg=45, icp=False, time_limit=None, max_edge_cost=1.1)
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
        res = search(P, cfg.alpha, None)
        assert res.goal is not None
        assert res.cost <= w * best + 1e-9
        if w == 1.0:
            assert res.cost == pytest.approx(best)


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
            runs.append((search(P, cfg.alpha, None), P.batches, P.hypotheses_scored))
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
    # bad input: clear errors naming the field, exit status 2, no output written
    bad = tmp_path / "bad.csv"
    for argv, field in [
        (["--scene-id", "9", "--im-id", "0"], "scene"),
        (["--scene-id", "1", "--im-id", "7"], "im_id"),
        (["--scene-id", "1", "--im-id", "0", "--obj-ids", "1,x"], "obj_ids"),
        (["--scene-id", "1", "--im-id", "0", "--obj-ids", "99"], "obj"),
        (["--scene-id", "1", "--im-id", "0", "--mask", str(tmp_path / "none.png")], "mask"),
    ]:
        rc = main(["estimate", "--bop", str(ds.root), *argv, "--out", str(bad)])
        err = capsys.readouterr().err
        assert rc == 2 and field in err, (argv, err)
        assert not bad.exists()
