"""Metrics on hand-computed cases, and the eval command against an independent implementation."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from perch_jax import metrics as M
from perch_jax.bop import BopDataset, Estimate, read_results, write_results
from perch_jax.symmetry import Symmetry, axis_angle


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
    from perch_jax.bop import GroundTruth

    gts = [GroundTruth(1, T_of(t=(0, 0, 1))), GroundTruth(1, T_of(t=(0.2, 0, 1))), GroundTruth(2, T_of(t=(-0.2, 0, 1)))]
    ests = [Estimate(1, 0, 1, 1, T_of(t=(0.19, 0, 1))), Estimate(1, 0, 1, 1, T_of(t=(0.01, 0, 1)))]
    pairs = dict(M.match_image(gts, ests, {1: CUBE, 2: CUBE}))
    assert pairs == {0: 1, 1: 0, 2: None}


def independent_adds_recall(bop_dir, csv_path) -> tuple[float, int]:
    """ADD-S < 0.1 d recall written separately: brute-force distances, greedy matching by score."""
    ds = BopDataset(bop_dir)
    ests = read_results(csv_path)
    hits = total = 0
    for s in ds.scene_ids():
        for i in ds.image_ids(s):
            pool = sorted([e for e in ests if e.scene_id == s and e.im_id == i], key=lambda e: -e.score)
            for g in ds.ground_truth(s, i):
                total += 1
                m = ds.load_model(g.obj_id)
                v = np.asarray(m.mesh.vertices)  # all vertices, as BOP does
                pg = v @ g.pose[:3, :3].T + g.pose[:3, 3]
                best, best_k = np.inf, None
                for k, e in enumerate(pool):
                    if e.obj_id != g.obj_id:
                        continue
                    pe = v @ e.pose[:3, :3].T + e.pose[:3, 3]
                    d = np.sqrt(((pg[:, None, :] - pe[None, :, :]) ** 2).sum(-1)).min(1).mean()
                    if d < best:
                        best, best_k = d, k
                if best_k is not None:
                    pool.pop(best_k)
                    hits += best < 0.1 * m.diameter
    return hits / total, total


@pytest.fixture(scope="module")
def synth_results(tmp_path_factory):
    """A small synthetic dataset and a results CSV of perturbed ground truth (some far off)."""
    from perch_jax.synth import SynthConfig, generate

    out = tmp_path_factory.mktemp("evalset")
    generate(out, SynthConfig(scenes=3, objects=(3, 4), clutter=(0, 1), models="demo", seed=4))
    ds = BopDataset(out)
    rng = np.random.default_rng(0)
    ests = []
    for s in ds.scene_ids():
        for g in ds.ground_truth(s, 0):
            T = g.pose.copy()
            T[:3, 3] += rng.normal(0, rng.choice([0.002, 0.01, 0.05]), 3)
            T[:3, :3] = axis_angle(rng.normal(size=3), rng.normal(0, 0.2)) @ T[:3, :3]
            ests.append(Estimate(s, 0, g.obj_id, float(rng.random()), T, 2.0))
    csv_path = out / "results.csv"
    write_results(csv_path, ests[:-1])  # one ground-truth instance left without an estimate
    return out, csv_path


def test_eval_agrees_with_an_independent_adds_recall(synth_results):
    from perch_jax.evaluate import evaluate

    bop_dir, csv_path = synth_results
    summary, matches = evaluate(bop_dir, csv_path, vsd=False)
    ref, n = independent_adds_recall(bop_dir, csv_path)
    assert summary["n_gt"] == n and summary["n_matched"] == n - 1
    assert abs(summary["adds_recall"] - ref) <= 0.03, (summary["adds_recall"], ref)
    assert 0 < summary["adds_recall"] < 1
    g = summary["grid"]
    assert g["20cm"]["180deg"] >= g["1cm"]["5deg"]


def test_eval_cli_json_and_plots(synth_results, tmp_path):
    bop_dir, csv_path = synth_results
    r = subprocess.run(
        [sys.executable, "-m", "perch_jax.cli", "eval", "--bop", str(bop_dir), "--results", str(csv_path), "--json", "--plots", str(tmp_path / "plots")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    for k in ("adds_recall", "n_gt", "n_est", "grid", "ar", "ar_vsd", "time_per_image_s"):
        assert k in s, k
    assert s["time_per_image_s"]["median"] == pytest.approx(2.0)
    assert (tmp_path / "plots" / "recall.png").exists() and len(list((tmp_path / "plots").glob("scene*.png"))) == 3


def test_eval_errors(synth_results, tmp_path):
    bop_dir, csv_path = synth_results
    rows = csv_path.read_text().splitlines()
    bad = tmp_path / "unknown.csv"
    bad.write_text("\n".join(rows[:2] + [rows[1].replace(",", ",", 2).split(",", 3)[0] + ",0,77," + rows[1].split(",", 3)[3]]) + "\n")
    r = subprocess.run(
        [sys.executable, "-m", "perch_jax.cli", "eval", "--bop", str(bop_dir), "--results", str(bad)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2 and "77" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "perch_jax.cli", "eval", "--bop", str(tmp_path / "none"), "--results", str(csv_path)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2 and "no such dataset" in r.stderr
