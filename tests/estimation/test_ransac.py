"""RANSAC pose candidates from correspondences and the PAC bound of Eq. 6.1 (issue 13, item 1c
and the bound of item 2): Kabsch against scipy's rotation alignment, the thesis's worked example,
and the observed rate at which drawn correspondences give a true-pose candidate against the bound."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from perch_jax.data import metrics as M
from perch_jax.errors import InputError
from perch_jax.estimation.correspondences import drawn_from_truth, from_keypoints, from_pairs
from perch_jax.estimation.ransac import kabsch, pac_bound, ransac_candidates, triplet_inlier_probability


def test_kabsch_recovers_rigid_transforms_as_scipy_does():
    rng = np.random.default_rng(0)
    B, k = 64, 5
    R = Rotation.random(B, random_state=1).as_matrix()
    t = rng.normal(0, 0.3, (B, 3))
    P = rng.normal(0, 0.05, (B, k, 3))
    Q = np.einsum("bij,bkj->bki", R, P) + t[:, None] + rng.normal(0, 1e-4, (B, k, 3))
    T = kabsch(P, Q)
    for b in range(B):
        ref, _ = Rotation.align_vectors(Q[b] - Q[b].mean(0), P[b] - P[b].mean(0))
        np.testing.assert_allclose(T[b, :3, :3], ref.as_matrix(), atol=1e-6)
    assert np.allclose(np.linalg.det(T[:, :3, :3]), 1.0)  # rotations, never reflections
    np.testing.assert_allclose(T[:, :3, 3], t, atol=5e-4)


def test_pac_bound_is_eq_6_1_and_the_thesis_example():
    # "5 objects, 50 % correct matches: 30 candidate poses each give >= 0.9, 47 give >= 0.99"
    assert pac_bound([0.5] * 5, 30) == pytest.approx(1 - 5 * 0.875**30) and pac_bound([0.5] * 5, 30) >= 0.9
    assert pac_bound([0.5] * 5, 29) < 0.9 <= pac_bound([0.5] * 5, 30)
    assert pac_bound([0.5] * 5, 46) < 0.99 <= pac_bound([0.5] * 5, 47)
    assert pac_bound([0.1, 0.2], 1) == 0.0  # clipped, never negative
    # distinct draws: C(k,3)/C(n,3), a little below r^3, approaching it as n grows
    assert triplet_inlier_probability(0.5, 60) == pytest.approx(30 * 29 * 28 / (60 * 59 * 58))
    assert triplet_inlier_probability(0.5, 60) < triplet_inlier_probability(0.5, 6000) < 0.125
    with pytest.raises(InputError):
        pac_bound([1.5], 3)


def test_drawn_correspondences_give_a_true_pose_candidate_at_least_as_often_as_the_bound(demo_models):
    """Three objects, 60 drawn matches each with 50 % inliers (2 mm noise), t candidates per
    object: over 300 scenes, the share in which every object has a candidate within ADD-S 0.1 d
    of its truth is at least Eq. 6.1's bound (exact for distinct triplets; sampling noise allowed
    for by 2.5 standard errors), and RANSAC's success follows t."""
    from perch_jax.geometry.volume import sample_surface

    rng = np.random.default_rng(7)
    names = ["bottle", "bowl", "box"] if "box" in demo_models else sorted(demo_models)[:3]
    models = [demo_models[n] for n in names]
    surf = [sample_surface(m.mesh, 500, np.random.default_rng(0))[0] for m in models]
    pts = [np.asarray(m.mesh.vertices)[:500] for m in models]
    diam = [float(np.linalg.norm(np.ptp(np.asarray(m.mesh.vertices), 0))) for m in models]
    trials, n, r = 300, 60, 0.5
    cloud = rng.uniform([-0.4, -0.3, 0.5], [0.4, 0.3, 1.2], (5000, 3))  # wrong matches: anywhere in the scene
    rates = {}
    for t in (10, 20):
        ok = 0
        for _ in range(trials):
            every = True
            for m, s, p, d in zip(models, surf, pts, diam):
                pose = np.eye(4)
                pose[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 30))).as_matrix()
                pose[:3, 3] = rng.uniform(-0.2, 0.2, 3) + [0, 0, 0.8]
                corr = drawn_from_truth(m.name, s, pose, n, r, rng, scene_points=cloud)
                assert corr.inlier_ratio == 0.5
                cands, _ = ransac_candidates(corr, t, rng)
                if min(M.adds(p, c, pose) for c in cands) >= 0.1 * d:
                    every = False
            ok += every
        rates[t] = ok / trials
        bound = pac_bound([r] * 3, t, n_matches=n)
        se = np.sqrt(max(bound * (1 - bound), 1e-4) / trials)
        assert rates[t] >= bound - 2.5 * se, (t, rates[t], bound)
    assert rates[20] > rates[10] and rates[20] >= pac_bound([r] * 3, 20) - 0.1  # the thesis's r^3 form too, near


def test_given_correspondences_are_checked():
    with pytest.raises(InputError, match="scene_points"):
        from_pairs("m", np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(InputError, match="model_points"):
        from_pairs("m", np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(InputError, match="NaN"):
        from_pairs("m", np.full((4, 3), np.nan), np.zeros((4, 3)))
    from perch_jax.geometry.camera import Camera

    cam = Camera(500.0, 500.0, 32.0, 24.0, 64, 48)
    depth = np.full((48, 64), 0.8)
    depth[0, 0] = 0  # missing: that match is dropped
    uv = np.array([[0, 0], [32, 24], [10, 5], [60, 40]], float)
    c = from_keypoints("m", np.ones((4, 3)), uv, depth, cam)
    assert len(c) == 3 and c.source == "keypoints"
    np.testing.assert_allclose(c.scene_points[0], [0.0, 0.0, 0.8])
    np.testing.assert_allclose(c.scene_points[1], [(10 - 32) / 500 * 0.8, (5 - 24) / 500 * 0.8, 0.8])


def test_distinct_poses_is_greedy_suppression_in_rank_order():
    """distinct_poses against a loop written from its definition (scipy's rotation angles):
    scanning in rank order, a pose is kept unless an earlier kept pose puts the centre within
    0.05 d of it and turns by at most 20 degrees; ``limit`` keeps the first ones. The poses are
    clusters around a few centres with spread on both sides of the thresholds."""
    from perch_jax.estimation.ransac import distinct_poses

    rng = np.random.default_rng(3)
    d, centre = 0.2, np.array([0.01, -0.02, 0.03])
    T = np.tile(np.eye(4), (300, 1, 1))
    base = Rotation.random(4, random_state=1)
    k = rng.integers(0, 4, 300)
    T[:, :3, :3] = (base[k] * Rotation.from_rotvec(rng.normal(0, np.radians(12), (300, 3)))).as_matrix()
    T[:, :3, 3] = rng.integers(0, 3, (300, 1)) * 0.05 + rng.normal(0, 0.006, (300, 3))

    def near(a, b):
        ca, cb = T[a, :3, :3] @ centre + T[a, :3, 3], T[b, :3, :3] @ centre + T[b, :3, 3]
        turn = np.degrees(Rotation.from_matrix(T[a, :3, :3].T @ T[b, :3, :3]).magnitude())
        return np.linalg.norm(ca - cb) < 0.05 * d and turn <= 20.0

    kept = []
    for i in range(len(T)):
        if not any(near(j, i) for j in kept):
            kept.append(i)
    got = distinct_poses(T, centre, d)
    assert 10 < len(kept) < 250  # the data straddles the thresholds
    np.testing.assert_array_equal(got, kept)
    np.testing.assert_array_equal(distinct_poses(T, centre, d, limit=7), kept[:7])
    with pytest.raises(InputError) as e:
        distinct_poses(T, centre, d, limit=0)
    assert e.value.field == "limit"
