"""The scorer engine: chunking, buckets, mixed batches, memoised composition, and the baseline."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from perch_jax.geometry import render as R
from perch_jax.scene.observation import make_observation
from perch_jax.scene.table import camera_poses, look_at_table
from perch_jax.scoring.scorer import Placement, Scorer, ScoreRequest


@pytest.fixture(scope="module")
def setup(demo_models, camera):
    T_ct = look_at_table(0.8, 50.0)
    depth = np.full((camera.height, camera.width), np.inf)
    truth = {}
    for n, (x, y) in {"bottle": (-0.08, 0.02), "bowl": (0.09, 0.0)}.items():
        m = demo_models[n]
        truth[n] = camera_poses(T_ct, m.resting.transforms, 0, x, y, 0.5)[0]
        d = R.render_full(m.render.meshlets, truth[n][None], camera)[0]
        depth = np.minimum(depth, np.where(d > 0, d, np.inf))
    depth[~np.isfinite(depth)] = 0
    s = Scorer()
    for m in demo_models.values():
        s.add_model(m)
    return s, s.add_scene(make_observation(depth, camera)), T_ct, truth


def grid(model, T_ct, n, seed=0):
    rng = np.random.default_rng(seed)
    return camera_poses(
        T_ct,
        model.resting.transforms,
        rng.integers(0, len(model.resting), n),
        rng.uniform(-0.15, 0.15, n),
        rng.uniform(-0.1, 0.1, n),
        rng.uniform(0, 6.28, n),
    )


def test_results_do_not_depend_on_batching(setup, demo_models):
    s, h, T_ct, _ = setup
    P = grid(demo_models["bottle"], T_ct, R.MAX_BATCH + 37)
    whole = s.score(ScoreRequest(h, "bottle", P)).counts
    a = s.score(ScoreRequest(h, "bottle", P[:37])).counts
    b = s.score(ScoreRequest(h, "bottle", P[37:])).counts
    for k in whole:
        assert np.array_equal(whole[k], np.concatenate([a[k], b[k]])), k


def test_mixed_model_requests_match_single_model_requests(setup, demo_models):
    s, h, T_ct, _ = setup
    Pb, Pw = grid(demo_models["bottle"], T_ct, 20, 1), grid(demo_models["bowl"], T_ct, 30, 2)
    ids = ["bottle"] * 20 + ["bowl"] * 30
    order = np.random.default_rng(3).permutation(50)
    P = np.concatenate([Pb, Pw])
    mixed = s.score(ScoreRequest(h, [ids[i] for i in order], P[order])).counts
    sep = {
        k: np.concatenate([s.score(ScoreRequest(h, "bottle", Pb)).counts[k], s.score(ScoreRequest(h, "bowl", Pw)).counts[k]]) for k in mixed
    }
    for k in mixed:
        assert np.array_equal(mixed[k], sep[k][order]), k


def test_true_poses_score_best(setup, demo_models):
    s, h, T_ct, truth = setup
    for n in truth:
        P = np.concatenate([truth[n][None], grid(demo_models[n], T_ct, 200, 7)])
        c = s.score(ScoreRequest(h, n, P, clutter=True)).cost(alpha=0.5, normalize=True)
        assert c[0] <= c.min() + 1e-9 and c[0] < np.percentile(c, 5)


def test_parent_depth_is_the_min_of_memoised_renders(setup, demo_models, camera):
    s, h, _, truth = setup
    pls = [Placement.of(n, P) for n, P in truth.items()]
    composed = s.compose(h, pls)
    cam = s.scoring_camera(h)
    singles = [R.render_full(demo_models[p.model_id].render.meshlets, p.matrix[None], cam)[0] for p in pls]
    ref = np.min([np.where(d > 0, d, np.inf) for d in singles], axis=0)
    assert np.array_equal(np.isfinite(composed), np.isfinite(ref))
    assert np.allclose(composed[np.isfinite(ref)], ref[np.isfinite(ref)])
    hits = s.stats["memo_hits"]
    s.compose(h, pls)
    assert s.stats["memo_hits"] == hits + len(pls)


def test_streams_of_batch_sizes_do_not_recompile(setup, demo_models):
    from perch_jax.scoring import cost as C

    s, h, T_ct, _ = setup
    s.score(ScoreRequest(h, "bottle", grid(demo_models["bottle"], T_ct, 200, 11)))
    before = (R.prepass._cache_size(), C.edge_counts._cache_size(), R.raster_items._cache_size())
    for i, n in enumerate([130, 250, 199, 256, 140, 222]):
        s.score(ScoreRequest(h, "bottle", grid(demo_models["bottle"], T_ct, n, 20 + i)))
    after = (R.prepass._cache_size(), C.edge_counts._cache_size(), R.raster_items._cache_size())
    assert after[0] == before[0] and after[1] == before[1]
    assert after[2] - before[2] <= len(R.KERNELS)


def test_candidate_subsets_score_as_fresh_renders(setup, demo_models):
    """Subsets of a candidate set (every batch bucket, and two chunks) count exactly what
    rendering them anew does."""
    s, h, T_ct, truth = setup
    N = R.MAX_BATCH + 188
    P = grid(demo_models["bowl"], T_ct, N, 31)
    cid = s.add_candidates(h, "bowl", P)
    parent = [Placement.of("bottle", truth["bottle"])]
    rng = np.random.default_rng(5)
    for n in (3, 40, 150, 300, N):
        idx = np.sort(rng.choice(N, n, replace=False))
        got = s.score_candidates(cid, parent, idx).counts
        ref = s.score(ScoreRequest(h, "bowl", P[idx], parent=parent)).counts
        if n >= 40:  # the comparison is not vacuous: candidates seen, some hiding the bottle
            assert got["n_visible"].sum() > 0 and got["n_occluding"].sum() > 0
        for k in got:
            assert np.array_equal(got[k], ref[k]), (n, k)


def test_baseline_counts_equal_the_scorer(setup, demo_models):
    pytest.importorskip("libusb_package")
    from perch_jax.scoring.baseline import BaselineScorer

    try:
        base = BaselineScorer({n: demo_models[n] for n in ("bottle", "bowl")}, setup[0].scene(setup[1]))
    except ImportError as e:
        pytest.skip(f"open3d unavailable: {e}")
    s, h, T_ct, _ = setup
    for n in ("bottle", "bowl"):
        P = grid(demo_models[n], T_ct, 96, 5).astype(np.float32)
        ours = s.score(ScoreRequest(h, n, P)).counts
        theirs = base.score(n, P)
        for i, k in enumerate(["n_drawn", "n_occluding", "n_visible", "n_clutter", "n_r", "j_r", "n_o", "j_o"]):
            diff = np.abs(theirs[:, i] - ours[k])
            # Embree and our renderer differ on pixel centres exactly on an edge, at most 1 pixel.
            assert diff.max() <= 2 and (diff > 0).mean() < 0.05, (n, k, diff.max())


def test_bench_quick_json_smoke(tmp_path):
    """A tiny bench run prints one JSON line with the promised keys (the real runs are in BENCHMARKS.md)."""
    code = (
        "import json, sys; from perch_jax.scoring import bench; "
        "r = bench.run(quick=True, resolutions=[(160, 120)], batches=[16], n_models=2, baseline=False); print(json.dumps(r))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    for k in (
        "hypotheses_per_s",
        "baseline_hypotheses_per_s",
        "ratio",
        "resolution",
        "faces",
        "batch",
        "device",
        "jax_version",
        "peak_rss_mb",
    ):
        assert k in r
    assert r["hypotheses_per_s"] > 0 and r["resolution"] == "160x120"


def test_local_icp_recovers_a_pose_off_the_plane(demo_models, camera):
    """The set-up's 6-DoF ICP takes a hypothesis held on the plane to an object that is lifted by
    8 mm and tilted by 4 degrees (as real objects are against a fitted plane), against the
    rendered truth; the planar ICP cannot move it off the plane."""
    from scipy.spatial.transform import Rotation

    m = demo_models["box"]
    T_ct = look_at_table(0.7, 55.0)
    on_plane = camera_poses(T_ct, m.resting.transforms, 0, 0.0, 0.0, 0.3)[0]
    tilt = np.eye(4)
    tilt[:3, :3] = Rotation.from_rotvec([np.radians(4.0), 0, 0]).as_matrix()
    lift = np.eye(4)
    lift[2, 3] = 0.008
    T_tm = np.linalg.inv(T_ct) @ on_plane
    origin = np.eye(4)
    origin[:3, 3] = T_tm[:3, 3]
    truth_t = lift @ origin @ tilt @ np.linalg.inv(origin) @ T_tm  # tilted about the model origin, lifted
    depth = R.render_full(m.render.meshlets, (T_ct @ truth_t)[None], camera)[0]
    s = Scorer()
    s.add_model(m)
    h = s.add_scene(make_observation(depth, camera))
    start = camera_poses(T_ct, m.resting.transforms, 0, 0.006, -0.004, 0.3 + np.radians(5))[0]
    motion, matches, _ = s.refine_local_poses(
        h, "box", start[None], T_ct, max_dist=0.02, max_shift=0.02, max_lift=0.02, max_turn=0.2, max_tilt=0.2, iterations=25
    )
    assert matches[0] > 50
    T0 = np.linalg.inv(T_ct) @ start
    got = T0.copy()
    got[:3, :3] = Rotation.from_rotvec(motion[0, :3]).as_matrix() @ T0[:3, :3]
    got[:3, 3] = T0[:3, 3] + motion[0, 3:]
    assert np.abs(got[:3, 3] - truth_t[:3, 3]).max() < 0.003, (got[:3, 3], truth_t[:3, 3])  # 8 mm lift, 6 mm shift
    ang = np.degrees(Rotation.from_matrix(got[:3, :3] @ truth_t[:3, :3].T).magnitude())
    assert ang < 1.0, ang


def _bottle_icp_poses(setup, demo_models):
    """200 planar poses of the bottle: around it (matched) and over the bare table (nothing to match)."""
    s, h, T_ct, _ = setup
    m = demo_models["bottle"]
    rng = np.random.default_rng(5)
    n = 200
    x = np.concatenate([rng.uniform(-0.11, -0.05, n // 2), rng.uniform(0.2, 0.3, n // 2)])
    y, a = rng.uniform(-0.02, 0.06, n), rng.uniform(0, 6.28, n)
    return camera_poses(T_ct, m.resting.transforms, 0, x, y, a), np.stack([x, y], 1)


def _planar_kernel(setup, P, c, iterations, keep):
    from perch_jax.scoring.refine import icp_planar_points
    from perch_jax.scoring.scorer import PAD

    s, h, T_ct, _ = setup
    sc = s.scene(h)
    pm, nm = s._surface_samples("bottle", 400)
    lim = np.array([0.02, 0.02, 0.2, 1e-6], np.float32)
    out = icp_planar_points(
        pm, nm, P.astype(np.float32), c.astype(np.float32), T_ct.astype(np.float32), sc.normals["table"],
        R.intrinsics_array(sc.camera), lim, iterations=iterations, pad=PAD, keep=keep,
    )  # fmt: skip
    return tuple(np.asarray(v) for v in out)


def test_planar_icp_skips_only_poses_that_could_never_move(setup, demo_models):
    """refine_poses iterates only the poses with a correspondence where they start: its motions
    and counts are those of the ICP kernel run on every pose for every iteration (on the facing
    samples as refine_poses runs it: the first FACING_KEEP share, all for the poses with more)."""
    import math

    from perch_jax.scoring.scorer import FACING_KEEP

    s, h, T_ct, _ = setup
    P, c = _bottle_icp_poses(setup, demo_models)
    kw = dict(max_dist=0.02, max_shift=0.02, max_turn=0.2)
    motion, matches, facing = s.refine_poses(h, "bottle", P, c, T_ct, iterations=12, **kw)
    keep = math.ceil(FACING_KEEP * 400)
    mo, k, f = _planar_kernel(setup, P, c, 12, keep)
    over = f > keep
    if over.any():
        mo[over], k[over], f[over] = (v[over] for v in _planar_kernel(setup, P, c, 12, None))
    _, first, _ = s.refine_poses(h, "bottle", P, c, T_ct, iterations=1, **kw)
    assert (first == 0).sum() >= 20 and (first > 0).sum() >= 20  # both kinds are there
    assert np.array_equal(matches, k) and np.array_equal(facing, f)
    np.testing.assert_allclose(motion, mo, atol=1e-6)
    assert (matches[first == 0] == 0).all() and (motion[first == 0] == 0).all()


def test_icp_kernels_on_the_facing_samples_pair_what_they_pair_on_all(setup, demo_models, monkeypatch):
    """The ICP kernels on each pose's first ``keep`` facing samples (Scorer._icp_batches) against
    the kernels on every sample: the same facing counts, and after one Gauss-Newton step the same
    correspondences and motions to float32 rounding of the sums. With a FACING_KEEP under what
    many poses face, the scorer runs those again on all samples and still agrees."""
    import perch_jax.scoring.scorer as S

    s, h, T_ct, _ = setup
    P, c = _bottle_icp_poses(setup, demo_models)
    full = _planar_kernel(setup, P, c, 1, None)
    assert (full[1] > 0).sum() >= 20
    top = int(full[2].max())
    part = _planar_kernel(setup, P, c, 1, top)
    assert np.array_equal(part[1], full[1]) and np.array_equal(part[2], full[2])
    np.testing.assert_allclose(part[0], full[0], atol=1e-4)
    short = _planar_kernel(setup, P, c, 1, top // 2)  # too few slots: fewer pairs, the full facing count
    assert np.array_equal(short[2], full[2]) and (short[1] < full[1]).any()
    kw = dict(max_dist=0.02, max_shift=0.02, max_turn=0.2)
    lw = dict(max_dist=0.02, max_shift=0.02, max_lift=0.01, max_turn=0.2, max_tilt=0.1)
    local = s.refine_local_poses(h, "bottle", P, T_ct, iterations=1, **lw)
    monkeypatch.setattr(S, "FACING_KEEP", float(np.median(full[2])) / 400)  # about half the poses run again
    assert 0.2 < (full[2] > np.ceil(S.FACING_KEEP * 400)).mean() < 1
    for got, ref in (
        (s.refine_poses(h, "bottle", P, c, T_ct, iterations=1, **kw), full),
        (s.refine_local_poses(h, "bottle", P, T_ct, iterations=1, **lw), local),
    ):
        assert np.array_equal(got[1], ref[1]) and np.array_equal(got[2], ref[2])
        np.testing.assert_allclose(got[0], ref[0], atol=1e-4)


def test_subset_candidates_score_as_fresh_renders(setup, demo_models):
    """A subset taken on the device (no rendering) counts what rendering its poses anew does."""
    from perch_jax.errors import InputError

    s, h, T_ct, truth = setup
    N = 300
    P = grid(demo_models["bowl"], T_ct, N, 41)
    cid = s.add_candidates(h, "bowl", P)
    idx = np.sort(np.random.default_rng(2).choice(N, 57, replace=False))
    sub = s.subset_candidates(cid, idx)
    parent = [Placement.of("bottle", truth["bottle"])]
    got = s.score_candidates(sub, parent).counts
    ref = s.score(ScoreRequest(h, "bowl", P[idx], parent=parent)).counts
    assert got["n_visible"].sum() > 0
    for k in got:
        assert np.array_equal(got[k], ref[k]), k
    assert np.array_equal(s.candidates(sub)["boxes_np"], s.candidates(cid)["boxes_np"][idx])
    for bad in ([], [5, 5], [3, 1], [N]):
        with pytest.raises(InputError, match="indices"):
            s.subset_candidates(cid, bad)
