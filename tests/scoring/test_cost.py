"""Cost terms against independent references: scipy KD-tree neighbour counts and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from perch_jax.geometry.render import render_full
from perch_jax.scene.observation import make_observation
from perch_jax.scene.table import camera_poses, look_at_table
from perch_jax.scoring import cost as C
from perch_jax.scoring.scorer import Placement, Scorer, ScoreRequest


def test_window_radius_bounds_every_close_pair(camera):
    """Random point pairs within delta never project further apart than the window radius."""
    cam = camera.downsampled(2)
    rng = np.random.default_rng(0)
    delta, z_min = 0.005, 0.45
    tu, tv = cam.max_tan()
    ru = C.window_radius(delta, cam.fx, tu, z_min)
    rv = C.window_radius(delta, cam.fy, tv, z_min)
    # Points on pixel rays (the clouds are sampled on the pixel grid) at depth >= z_min.
    n = 200_000
    i, j = rng.integers(0, cam.height, n), rng.integers(0, cam.width, n)
    z = rng.uniform(z_min, 2.0, n)
    p = np.stack([(j - cam.cx) / cam.fx * z, (i - cam.cy) / cam.fy * z, z], 1)
    step = rng.normal(size=(n, 3))
    step *= (delta * rng.uniform(0, 1, n) ** (1 / 3) / np.linalg.norm(step, axis=1))[:, None]
    q = p + step
    ok = q[:, 2] >= z_min
    uq = cam.fx * q[:, 0] / q[:, 2] + cam.cx
    vq = cam.fy * q[:, 1] / q[:, 2] + cam.cy
    # q is off the pixel grid here, so the continuous bound applies; on the grid offsets are whole
    # pixels and the radius is its floor.
    bu = cam.fx * delta * math.sqrt(1 + tu * tu) / z_min
    bv = cam.fy * delta * math.sqrt(1 + tv * tv) / z_min
    assert ru == math.floor(bu) and rv == math.floor(bv)
    assert np.all(np.abs(uq - j)[ok] <= bu) and np.all(np.abs(vq - i)[ok] <= bv)
    assert np.abs(uq - j)[ok].max() > bu - 1  # and the bound is not loose by more than a pixel


@pytest.fixture(scope="module")
def scene(demo_models, camera):
    """Three demo objects on a table; the can is partly hidden behind the box."""
    T_ct = look_at_table(0.75, 45.0)
    placed = {"box": (0, -0.06, -0.06, 0.3), "can": (1, -0.04, 0.12, 0.0), "mug": (0, 0.16, 0.0, 1.0)}
    depth = np.full((camera.height, camera.width), np.inf)
    poses = {}
    for n, (k, x, y, yaw) in placed.items():
        m = demo_models[n]
        poses[n] = camera_poses(T_ct, m.resting.transforms, k, x, y, yaw)[0]
        d = render_full(m.render.meshlets, poses[n][None], camera)[0]
        depth = np.minimum(depth, np.where(d > 0, d, np.inf))
    depth[~np.isfinite(depth)] = 0
    depth = np.where(depth > 0, depth + np.random.default_rng(5).normal(0, 0.001, depth.shape), 0)
    scorer = Scorer()
    for m in demo_models.values():
        scorer.add_model(m)
    handle = scorer.add_scene(make_observation(depth, camera))
    return scorer, handle, poses, T_ct


def reference_counts(scorer, handle, model, pose, parent, clutter=False):
    """Brute-force counts with KD-trees over the very same clouds the scorer sees."""
    sc = scorer.scene(handle)
    cam, zs, delta = sc.camera, sc.depth, sc.delta
    valid = zs > 0
    Q = cam.backproject(zs)
    tree_obs = cKDTree(Q[valid])
    D = render_full(model.render.meshlets, pose[None].astype(np.float32), cam)[0]
    D = np.where(D > 0, D, np.inf)
    Dp = scorer.compose(handle, parent)
    drawn = np.isfinite(D)
    visible = drawn & (D < Dp)
    clutter_m = visible & valid & (zs < D - delta) if clutter else np.zeros_like(visible)
    vis_c = visible & ~clutter_m
    R_pts = cam.backproject(np.where(vis_c, D, 0))[vis_c]
    jr = int((tree_obs.query(R_pts, distance_upper_bound=delta)[0] > delta).sum()) if len(R_pts) else 0
    # V(O): the same voxel rule as the kernel, computed here in float64 by the numpy grid lookup.
    qm = (Q - pose[:3, 3]) @ pose[:3, :3]
    in_v = valid & (model.volume.lookup(qm) <= delta)
    if len(R_pts):
        jo = int((cKDTree(R_pts).query(Q[in_v], distance_upper_bound=delta)[0] > delta).sum())
    else:
        jo = int(in_v.sum())
    occl = drawn & np.isfinite(Dp) & (D < Dp - scorer.config.occlusion_tol)
    return {
        "n_drawn": int(drawn.sum()),
        "n_occluding": int(occl.sum()),
        "n_visible": int(visible.sum()),
        "n_clutter": int(clutter_m.sum()),
        "n_r": int(vis_c.sum()),
        "j_r": jr,
        "n_o": int(in_v.sum()),
        "j_o": jo,
    }


@pytest.mark.parametrize("clutter", [False, True])
def test_counts_equal_kdtree_counts(scene, demo_models, clutter):
    scorer, handle, poses, T_ct = scene
    assert scorer.scene(handle).exact
    m = demo_models["can"]
    rng = np.random.default_rng(1)
    # The true pose, and perturbations of it (some overlapping the box, some off the object).
    P = [poses["can"]]
    for _ in range(11):
        k, x, y, yaw = 1, -0.04 + rng.normal(0, 0.02), 0.12 + rng.normal(0, 0.02), rng.uniform(0, 6.3)
        P.append(camera_poses(T_ct, m.resting.transforms, k, x, y, yaw)[0])
    P = np.stack(P)
    parent = [Placement.of("box", poses["box"])]
    res = scorer.score(ScoreRequest(handle, "can", P, parent=parent, clutter=clutter))
    for b in range(len(P)):
        ref = reference_counts(scorer, handle, m, P[b], parent, clutter)
        for k in ("n_drawn", "n_occluding", "n_visible", "n_clutter", "n_r", "j_r"):
            assert res.counts[k][b] == ref[k], (b, k, res.counts[k][b], ref[k])
        # V(O) membership is a float32 voxel lookup in the kernel: points within float rounding
        # of a voxel boundary may fall either side, nothing more.
        assert abs(int(res.counts["n_o"][b]) - ref["n_o"]) <= max(2, 0.005 * ref["n_o"]), (b, res.counts["n_o"][b], ref["n_o"])
        assert abs(int(res.counts["j_o"][b]) - ref["j_o"]) <= max(2, 0.005 * ref["n_o"]), (b, res.counts["j_o"][b], ref["j_o"])
    assert res.counts["j_r"][0] + res.counts["j_o"][0] < np.median(res.counts["j_r"][1:] + res.counts["j_o"][1:])


def test_occlusion_test_prunes_non_monotone_successors(scene):
    """R_{i-1} must be a subset of R_i: adding the box in front of the can hides the can."""
    scorer, handle, poses, _ = scene
    in_front = scorer.score(ScoreRequest(handle, "box", poses["box"][None], parent=[Placement.of("can", poses["can"])]))
    behind = scorer.score(ScoreRequest(handle, "can", poses["can"][None], parent=[Placement.of("box", poses["box"])]))
    assert in_front.occludes()[0] and in_front.counts["n_occluding"][0] > 10
    assert not behind.occludes()[0]
    assert behind.counts["n_visible"][0] < behind.counts["n_drawn"][0]  # partly hidden by the box


def test_edge_costs_sum_to_the_full_explanation_cost(scene):
    """Eq. 3.3: along a monotone order the edge costs plus the last residual equal Eq. 3.1's J."""
    scorer, handle, poses, _ = scene
    order = ["mug", "box", "can"]  # the box occludes the can, so the box comes first
    total, parent = 0, []
    for i, n in enumerate(order):
        last = i == len(order) - 1
        res = scorer.score(ScoreRequest(handle, n, poses[n][None], parent=list(parent), residual=last))
        assert not res.occludes()[0]
        total += res.cost(residual=last)[0]
        parent.append(Placement.of(n, poses[n]))
    full = scorer.evaluate(handle, parent)
    J = full["j_o"] + full["j_r"]
    # Equal up to observed points near two objects' surfaces, which the decomposition counts per
    # object (thesis Eq. 3.3 assumes they do not exist).
    assert abs(total - J) <= 0.01 * full["n_observed"] + 5, (total, J)


def test_residual_counts_unexplained_points_outside_all_volumes(scene, demo_models):
    scorer, handle, poses, _ = scene
    parent = [Placement.of("mug", poses["mug"]), Placement.of("box", poses["box"])]
    res = scorer.score(ScoreRequest(handle, "can", poses["can"][None], parent=parent, residual=True))
    # Brute force: observed points outside all three volumes and unexplained by the 3-object render.
    sc = scorer.scene(handle)
    cam, zs, delta = sc.camera, sc.depth, sc.delta
    valid = zs > 0
    Q = cam.backproject(zs)
    placements = parent + [Placement.of("can", poses["can"])]
    D = scorer.compose(handle, placements)
    R_pts = cam.backproject(np.where(np.isfinite(D), D, 0))[np.isfinite(D)]
    unexplained = np.zeros_like(valid)
    d, _ = cKDTree(R_pts).query(Q[valid], distance_upper_bound=delta)
    unexplained[valid] = d > delta
    outside = valid.copy()
    for pl in placements:
        T = pl.matrix
        outside &= demo_models[pl.model_id].volume.lookup((Q - T[:3, 3]) @ T[:3, :3]) > delta
    ref = int((outside & unexplained).sum())
    assert abs(int(res.residual[0]) - ref) <= max(3, 0.01 * valid.sum()), (res.residual[0], ref)


def test_normalised_costs_are_fractions(scene):
    scorer, handle, poses, T_ct = scene
    m = scorer.model("mug")
    P = camera_poses(T_ct, m.resting.transforms, 0, np.linspace(-0.2, 0.2, 9), 0.0, 0.0)
    res = scorer.score(ScoreRequest(handle, "mug", P, clutter=True))
    c = res.cost(normalize=True, alpha=0.5)
    assert np.all(c >= 0) and np.all(c <= 2.5)
    jr = res.counts["j_r"] / np.maximum(res.counts["n_r"], 1)
    assert np.all((jr >= 0) & (jr <= 1))


def test_clutter_mode_explains_occluded_objects_cheaply(scene):
    """C-PERCH: with the box unmodelled, the can behind it is occluded by clutter, not unexplained."""
    scorer, handle, poses, _ = scene
    res_plain = scorer.score(ScoreRequest(handle, "can", poses["can"][None]))
    res_clutter = scorer.score(ScoreRequest(handle, "can", poses["can"][None], clutter=True))
    assert res_clutter.counts["n_clutter"][0] > 20
    assert res_plain.cost()[0] > res_clutter.cost(alpha=0.0)[0]
    assert math.isclose(res_clutter.cost(alpha=1.0)[0] - res_clutter.cost(alpha=0.0)[0], res_clutter.counts["n_clutter"][0])
