"""Metrics on hand-computed cases, and the eval command against an independent implementation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from perch_jax.data import metrics as M
from perch_jax.data.bop import Estimate
from perch_jax.geometry.symmetry import Symmetry, axis_angle


def T_of(R=np.eye(3), t=(0, 0, 0)):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


CUBE = np.array([[x, y, z] for x in (-0.05, 0.05) for y in (-0.05, 0.05) for z in (-0.05, 0.05)])


def test_add_and_adds_hand_computed():
    gt = T_of(t=(0, 0, 1))
    est = T_of(t=(0.01, 0, 1))
    assert M.add(CUBE, est, gt) == pytest.approx(0.01)
    assert M.adds(CUBE, est, gt) == pytest.approx(0.01)
    # a 90 degree turn maps the cube's corners onto themselves: ADD-S 0, ADD large
    est = T_of(axis_angle([0, 0, 1], math.pi / 2), (0, 0, 1))
    assert M.adds(CUBE, est, gt) == pytest.approx(0.0, abs=1e-12)
    assert M.add(CUBE, est, gt) == pytest.approx(0.1 * math.sqrt(2) / 2 * math.sqrt(2), rel=1e-6)  # corner moves 0.1 m


def test_mssd_and_mspd_honour_symmetry():
    gt = T_of(t=(0, 0, 1))
    est = T_of(axis_angle([0, 0, 1], math.pi / 2), (0, 0, 1))
    assert M.mssd(CUBE, est, gt, Symmetry("discrete", (0, 0, 1), 4)) == pytest.approx(0.0, abs=1e-12)
    assert M.mssd(CUBE, est, gt, Symmetry()) == pytest.approx(0.1, rel=1e-6)
    K = np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]])
    shift = T_of(t=(0.002, 0, 1))  # every point moves 2 mm at ~1 m: about 1 px
    e = M.mspd(CUBE, shift, gt, Symmetry(), K)
    assert e == pytest.approx(500 * 0.002 / 0.95, rel=1e-6)  # the nearest corners, at z = 0.95


def test_table_errors_hand_computed():
    T_ct = T_of(axis_angle([1, 0, 0], math.radians(-130)), (0.1, 0.05, 0.7))
    gt = T_ct @ T_of(axis_angle([0, 0, 1], 0.3), (0.02, -0.03, 0.05))
    est = T_ct @ T_of(axis_angle([0, 0, 1], 0.3 + math.radians(25)), (0.05, 0.01, 0.05))
    dt, dyaw = M.table_errors(est, gt, T_ct, Symmetry())
    assert dt == pytest.approx(0.05) and math.degrees(dyaw) == pytest.approx(25)
    # with 4-fold symmetry about the vertical, 100 degrees is 10 degrees
    est = T_ct @ T_of(axis_angle([0, 0, 1], 0.3 + math.radians(100)), (0.02, -0.03, 0.05))
    assert math.degrees(M.table_errors(est, gt, T_ct, Symmetry("discrete", (0, 0, 1), 4))[1]) == pytest.approx(10, abs=1e-6)
    assert M.table_errors(est, gt, T_ct, Symmetry("continuous"))[1] == pytest.approx(0, abs=1e-9)


def test_vsd_hand_computed():
    K = np.array([[500, 0, 15.5], [0, 500, 15.5], [0, 0, 1.0]])
    test = np.zeros((32, 32))
    gt = np.zeros((32, 32))
    gt[8:24, 8:24] = 1.0
    test[:] = gt
    assert M.vsd(test, gt, gt, K, diameter=0.1) == pytest.approx([0.0] * 10)
    far = np.zeros((32, 32))
    far[0:4, 0:4] = 1.0  # disjoint from the true silhouette
    assert M.vsd(test, far, gt, K, diameter=0.1) == pytest.approx([1.0] * 10)
    off = gt.copy()
    off[8:16, 8:24] += 0.02  # half the surface 2 cm behind
    e = M.vsd(test, off, gt, K, diameter=0.1)
    # Those pixels are visible in the GT pose and covered by the estimate, so (bop19) they stay in
    # the intersection with a distance of 0.2 diameters: wrong for tau <= 0.2, right above.
    assert e[:4] == pytest.approx([0.5] * 4, abs=0.02) and e[4:] == pytest.approx([0.0] * 6, abs=1e-9)


def test_matching_is_one_to_one_per_object():
    from perch_jax.data.bop import GroundTruth

    gts = [GroundTruth(1, T_of(t=(0, 0, 1))), GroundTruth(1, T_of(t=(0.2, 0, 1))), GroundTruth(2, T_of(t=(-0.2, 0, 1)))]
    ests = [Estimate(1, 0, 1, 1, T_of(t=(0.19, 0, 1))), Estimate(1, 0, 1, 1, T_of(t=(0.01, 0, 1)))]
    pairs = dict(M.match_image(gts, ests, {1: CUBE, 2: CUBE}))
    assert pairs == {0: 1, 1: 0, 2: None}


def test_nearest_point_errors_match_a_brute_force_per_pose():
    from scipy.spatial.distance import cdist

    from perch_jax.data.evaluate import nearest_point_errors
    from perch_jax.data.metrics import transform

    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 3))
    gt = np.eye(4)
    poses = np.repeat(np.eye(4)[None], 4, 0)
    poses[:, :3, 3] = rng.normal(size=(4, 3)) * 0.1
    want = [cdist(transform(pts, P), transform(pts, gt)).min(1).mean() for P in poses]
    np.testing.assert_allclose(nearest_point_errors(pts, poses, gt), want, rtol=1e-9)
    assert nearest_point_errors(pts, gt[None], gt)[0] == 0.0
