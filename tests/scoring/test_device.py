"""One device, many searches: concurrent Scorers on a shared Device get their cost-kernel calls
coalesced, and each gets exactly the counts it gets alone."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from perch_jax.geometry import render as R
from perch_jax.scene.observation import make_observation
from perch_jax.scene.table import camera_poses, look_at_table
from perch_jax.scoring.device import Device
from perch_jax.scoring.scorer import Placement, Scorer, ScoreRequest


def _frame(models, camera, layout, elevation):
    """(depth, camera-from-table, truth): the layout's models at rest on a table, seen from ``elevation``."""
    T_ct = look_at_table(0.8, elevation)
    depth = np.full((camera.height, camera.width), np.inf)
    truth = {}
    for n, (x, y, yaw) in layout.items():
        truth[n] = camera_poses(T_ct, models[n].resting.transforms, 0, x, y, yaw)[0]
        d = R.render_full(models[n].render.meshlets, truth[n][None], camera)[0]
        depth = np.minimum(depth, np.where(d > 0, d, np.inf))
    depth[~np.isfinite(depth)] = 0
    return depth, T_ct, truth


def _poses(model, T_ct, n, seed):
    rng = np.random.default_rng(seed)
    return camera_poses(
        T_ct, model.resting.transforms, rng.integers(0, len(model.resting), n),
        rng.uniform(-0.15, 0.15, n), rng.uniform(-0.1, 0.1, n), rng.uniform(0, 6.28, n),
    )  # fmt: skip


@pytest.fixture(scope="module")
def searches(demo_models, camera):
    """Four 'searches': different frames, each with candidate poses of two models and a parent."""
    layouts = [
        {"bottle": (-0.08, 0.02, 0.5), "bowl": (0.09, 0.0, 0.0)},
        {"bottle": (0.05, -0.03, 1.0), "bowl": (-0.07, 0.04, 2.0)},
        {"bottle": (0.0, 0.05, 2.5), "bowl": (0.1, -0.05, 1.0)},
        {"bottle": (-0.1, -0.02, 3.0), "bowl": (0.02, 0.06, 0.3)},
    ]
    out = []
    for k, lay in enumerate(layouts):
        depth, T_ct, truth = _frame(demo_models, camera, lay, 40.0 + 5 * k)
        out.append(
            {
                "observation": make_observation(depth, camera),
                "bottle": _poses(demo_models["bottle"], T_ct, 300 + 50 * k, k),
                "bowl": _poses(demo_models["bowl"], T_ct, 90, 10 + k),
                "parent": [Placement.of("bowl", truth["bowl"])],
            }
        )
    return out


def _run(scorer: Scorer, models, s: dict) -> list[dict]:
    """What one search asks: candidate sets scored alone and against a parent (with clutter and
    the residual), and a plain request; returns every answer's counts."""
    for m in models.values():
        scorer.add_model(m)
    h = scorer.add_scene(s["observation"])
    cb = scorer.add_candidates(h, "bottle", s["bottle"])
    cw = scorer.add_candidates(h, "bowl", s["bowl"])
    res = [
        scorer.score_candidates(cb),
        scorer.score_candidates(cw),
        scorer.score_candidates(cb, s["parent"], clutter=True, residual=True),
        scorer.score_candidates(cb, s["parent"], indices=np.arange(0, len(s["bottle"]), 3)),
        scorer.score(ScoreRequest(h, ["bottle"] * 20 + ["bowl"] * 20, np.concatenate([s["bottle"][:20], s["bowl"][:20]]))),
    ]
    out = []
    for r in res:
        d = dict(r.counts)
        if r.residual is not None:
            d["residual"] = r.residual
        out.append(d)
    return out


def test_concurrent_searches_share_device_calls_and_get_their_own_counts(searches, demo_models):
    alone = [_run(Scorer(), demo_models, s) for s in searches]
    # a generous wait: the four threads' calls meet in the device calls (a lone thread never waits)
    dev = Device(max_wait=2.0, active_window=5.0)
    calls = []
    dev.on_call = lambda rows, chunks, clients: calls.append((rows, chunks, clients))
    together = [None] * len(searches)
    errors = []
    barrier = threading.Barrier(len(searches))

    def go(k):
        try:
            scorer = Scorer(device=dev)
            barrier.wait()
            together[k] = _run(scorer, demo_models, searches[k])
        except BaseException as e:  # reported below
            errors.append(e)

    threads = [threading.Thread(target=go, args=(k,)) for k in range(len(searches))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(300)
    assert not errors, errors
    assert not any(t.is_alive() for t in threads), "a search hung"
    for k, (a, b) in enumerate(zip(alone, together)):
        for i, (ra, rb) in enumerate(zip(a, b)):
            assert ra.keys() == rb.keys()
            for key in ra:
                assert np.array_equal(ra[key], rb[key]), (k, i, key)
    # calls of several searches did share device calls, bigger than any one search's call
    assert dev.stats["coalesced_calls"] > 0
    biggest_single = max(len(s["bottle"]) for s in searches)
    assert max(rows for rows, _, clients in calls if clients > 1) > biggest_single
    # a shared device uploads each mesh once for all the searches
    assert len(dev._models) == len(demo_models)


def test_device_calls_hold_at_most_max_rows_with_the_same_counts(searches, demo_models):
    """A device of max_rows 512 cuts a 1,200-candidate call into device calls of at most 512 rows;
    the default (2,048) joins them into one; the counts are the same."""
    s = searches[0]
    poses = np.concatenate([s["bottle"]] * 4)
    got = {}
    for rows in (R.MAX_BATCH, 4 * R.MAX_BATCH):
        dev = Device(max_wait=0.0, max_rows=rows)
        scorer = Scorer(device=dev)
        for m in demo_models.values():
            scorer.add_model(m)
        h = scorer.add_scene(s["observation"])
        cid = scorer.add_candidates(h, "bottle", poses)
        got[rows] = (scorer.score_candidates(cid, s["parent"], clutter=True).counts, {sh[0][0] for sh in dev._shapes})
    assert max(got[R.MAX_BATCH][1]) <= R.MAX_BATCH
    assert max(got[4 * R.MAX_BATCH][1]) > R.MAX_BATCH  # 1,200 candidates joined into one call
    for k in got[R.MAX_BATCH][0]:
        assert np.array_equal(got[R.MAX_BATCH][0][k], got[4 * R.MAX_BATCH][0][k]), k
    with pytest.raises(ValueError, match="max_rows"):
        Device(max_rows=0)


def test_an_error_in_a_shared_device_call_reaches_its_callers(searches, demo_models):
    dev = Device(max_wait=0.0)
    scorer = Scorer(device=dev)
    for m in demo_models.values():
        scorer.add_model(m)
    h = scorer.add_scene(searches[0]["observation"])
    cid = scorer.add_candidates(h, "bottle", searches[0]["bottle"][:10])
    good = scorer.score_candidates(cid).counts
    real = dev.bank

    def lost():
        raise RuntimeError("device lost")

    dev.bank = lost  # the device call fails
    with pytest.raises(RuntimeError, match="device lost"):
        scorer.score_candidates(cid)
    dev.bank = real
    again = scorer.score_candidates(cid).counts  # the device is not left stuck
    assert all(np.array_equal(good[k], again[k]) for k in good)


def test_a_full_device_queue_refuses_with_device_full(searches, demo_models):
    """Past max_pending queued candidates a call raises DeviceFull (a service's 503 with
    Retry-After) instead of queueing without bound; a lone call bigger than the bound still runs."""
    from perch_jax.errors import DeviceFull

    dev = Device(max_wait=0.0, max_pending=100)
    scorer = Scorer(device=dev)
    for m in demo_models.values():
        scorer.add_model(m)
    h = scorer.add_scene(searches[0]["observation"])
    cid = scorer.add_candidates(h, "bottle", searches[0]["bottle"][:200])
    assert len(scorer.score_candidates(cid).counts["j_r"]) == 200  # nothing queued: runs
    release = threading.Event()
    real = dev._run

    def slow(batch):  # hold the device while a second caller arrives
        release.wait(60)
        real(batch)

    dev._run = slow
    first = threading.Thread(target=scorer.score_candidates, args=(cid,))
    first.start()
    for _ in range(200):
        if dev._leader:
            break
        threading.Event().wait(0.05)
    other = Scorer(device=dev)
    other.add_model(demo_models["bottle"])
    h2 = other.add_scene(searches[1]["observation"])
    c2 = other.add_candidates(h2, "bottle", searches[1]["bottle"][:80])
    waiter = threading.Thread(target=other.score_candidates, args=(c2,))
    waiter.start()  # 80 queued (the first call's 200 are on the device, not queued)
    for _ in range(200):
        if dev._pending:
            break
        threading.Event().wait(0.05)
    with pytest.raises(DeviceFull) as e:
        other.score_candidates(c2)  # 80 queued + 80 > 100
    assert e.value.retry_after >= 1
    release.set()
    first.join(60)
    waiter.join(60)
    assert dev.stats["refused"] == 1
