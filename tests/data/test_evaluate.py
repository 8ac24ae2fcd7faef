"""``perch-jax eval`` against an independent ADD-S recall, its CLI and its errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from perch_jax.data.bop import BopDataset, Estimate, read_results, write_results
from perch_jax.geometry.symmetry import axis_angle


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
    from perch_jax.data.synth import SynthConfig, generate

    out = tmp_path_factory.mktemp("evalset")
    generate(out, SynthConfig(scenes=3, objects=(3, 4), clutter=(0, 1), models="demo", seed=4, width=320, height=240))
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
    from perch_jax.data.evaluate import evaluate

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
