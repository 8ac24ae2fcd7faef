"""Durable jobs on a real uvicorn server: a job of several BOP frames survives ``kill -9`` of the
server mid-job (after a restart every frame has one result, none twice, and the finished frames
are not redone), and cancelling stops a job within one frame."""

from __future__ import annotations

import shutil
import signal
import sqlite3
import time

import pytest

from tests.server.conftest import start_server, stop_server

httpx = pytest.importorskip("httpx")

# cheap and reproducible: a coarse grid, no polish, an expansion budget
CONFIG = {"time_limit": 300, "max_expansions": 5, "grid_step": 0.08, "yaw_step_deg": 45, "polish": False}


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory, synth_bench):
    """A server data dir with the synthetic frames under it (jobs name folders under the data dir)."""
    d = tmp_path_factory.mktemp("perch-data")
    shutil.copytree(synth_bench, d / "bench")
    return d


def _wait(c, jid, pred, timeout):
    t0 = time.time()
    while time.time() - t0 < timeout:
        j = c.get(f"/v1/jobs/{jid}").json()
        if pred(j):
            return j
        time.sleep(0.3)
    raise AssertionError(f"job {jid} not there after {timeout} s: {j}")


def test_a_job_survives_kill_9_and_cancel_stops_within_a_frame(data_dir):
    proc, url = start_server(data_dir)
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            r = c.post("/v1/jobs", json={"bop": "bench", "config": CONFIG})
            assert r.status_code == 201, r.text
            jid = r.json()["id"]
            assert r.json()["frames"] == 2
            _wait(c, jid, lambda j: j["frames_done"] >= 1, 600)
        proc.send_signal(signal.SIGKILL)  # mid-job: frame 2 of 2 is being estimated
        proc.wait(10)
        with sqlite3.connect(data_dir / "jobs.sqlite3") as db:
            before = dict(db.execute("SELECT idx, finished FROM frames WHERE job_id = ?", (jid,)).fetchall())
        assert len(before) == 1  # killed while the second frame was being estimated
        proc, url = start_server(data_dir)
        with httpx.Client(base_url=url, timeout=60) as c:
            j = _wait(c, jid, lambda j: j["state"] == "done", 900)
            assert j["frames_done"] == 2 and j["frames_failed"] == 0
            res = c.get(f"/v1/jobs/{jid}/result").json()
            assert sorted(f["frame"] for f in res["frames"]) == [0, 1]  # every frame once
            with sqlite3.connect(data_dir / "jobs.sqlite3") as db:
                after = dict(db.execute("SELECT idx, finished FROM frames WHERE job_id = ?", (jid,)).fetchall())
            assert all(after[i] == t for i, t in before.items())  # the finished frames were not redone
            csv = c.get(f"/v1/jobs/{jid}/result", headers={"Accept": "text/csv"})
            assert csv.headers["content-type"].startswith("text/csv")
            lines = csv.text.strip().splitlines()
            n_est = sum(len(f["estimates"]) for f in res["frames"])  # objects not found have no row
            assert lines[0] == "scene_id,im_id,obj_id,score,R,t,time" and len(lines) == 1 + n_est and n_est >= 2
            events = c.get(f"/v1/jobs/{jid}/events").text
            assert "event: progress" in events and events.rstrip().endswith('data: {"state": "done"}')
            assert "event: incumbent" in events  # the frames' searches streamed their anytime incumbents
            # cancel: a running job stops after the frame it is on; a queued one never starts
            a = c.post("/v1/jobs", json={"bop": "bench", "config": CONFIG}).json()["id"]
            b = c.post("/v1/jobs", json={"bop": "bench", "config": CONFIG}).json()["id"]
            _wait(c, a, lambda j: j["state"] == "running", 60)
            assert c.delete(f"/v1/jobs/{b}").json()["state"] == "cancelled"
            assert c.delete(f"/v1/jobs/{a}").json()["state"] == "cancelled"
            n_at_cancel = c.get(f"/v1/jobs/{a}").json()["frames_done"]
            time.sleep(1)
            _wait(c, a, lambda j: "perch_queue_depth 0.0" in c.get("/metrics").text, 600)
            assert c.get(f"/v1/jobs/{a}").json()["frames_done"] <= n_at_cancel + 1
            assert c.get(f"/v1/jobs/{b}").json()["frames_done"] == 0
            assert c.get("/v1/jobs/j-nope").status_code == 404
            for rel in ("../..", "bench\x00"):  # outside the data dir; a NUL no path can hold (was a 500)
                bad = c.post("/v1/jobs", json={"bop": rel, "config": CONFIG})
                assert bad.status_code == 422 and bad.json()["field"] == "bop", rel
    finally:
        stop_server(proc)


def test_submit_and_job_commands(data_dir, tmp_path, capsys):
    """``perch-jax submit`` uploads a BOP folder's models and frames, waits with a progress bar and
    writes the BOP results; ``perch-jax job status/results`` read the same job back."""
    import csv
    import json

    from perch_jax.cli.main import main

    proc, url = start_server(tmp_path / "server-data")
    try:
        opts = ["--max-expansions", "5", "--grid-step", "0.08", "--yaw-step", "45", "--time-limit", "300"]
        out = tmp_path / "r.csv"
        assert main(["submit", "--server", url, "--bop", str(data_dir / "bench"), "--scene-ids", "1", *opts, "--out", str(out)]) == 0
        cap = capsys.readouterr()
        jid = cap.out.strip().splitlines()[0]
        assert jid.startswith("j-") and "1/1 frames" in cap.err
        rows = list(csv.reader(open(out)))
        assert rows[0] == ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"] and len(rows) == 3
        assert {r[0] for r in rows[1:]} == {"1"}
        assert main(["job", "status", jid, "--server", url]) == 0
        assert json.loads(capsys.readouterr().out)["state"] == "done"
        assert main(["job", "results", jid, "--server", url, "--out", str(tmp_path / "again.csv")]) == 0
        assert (tmp_path / "again.csv").read_text() == out.read_text()
        assert main(["job", "status", "j-nope", "--server", url]) == 2
    finally:
        stop_server(proc)


def test_a_full_queue_answers_429_with_retry_after(data_dir, tmp_path):
    """With one estimate at a time and no room to wait (PERCH_JAX_MAX_RUNNING=1,
    PERCH_JAX_MAX_WAITING=0) an estimate that arrives while a job's frame holds the device gets 429 and a Retry-After header, not a hang."""
    import base64

    from perch_jax.data.bop import BopDataset

    ds = BopDataset(data_dir / "bench")
    proc, url = start_server(data_dir, PERCH_JAX_MAX_RUNNING=1, PERCH_JAX_MAX_WAITING=0)
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            g = ds.ground_truth(1, 0)[0]
            mi = ds.model_info(g.obj_id)
            mid = c.post("/v1/models", files={"file": (mi.path.name, mi.path.read_bytes())}, data={"units": mi.units}).json()["id"]
            jid = c.post("/v1/jobs", json={"bop": "bench", "config": CONFIG}).json()["id"]
            _wait(c, jid, lambda j: c.get("/v1/health").json()["queue_depth"] >= 1, 120)
            cam, scale = ds.camera(1, 0)
            k = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width, "height": cam.height}
            frame = {"intrinsics": k, "depth_png": base64.b64encode(ds.depth_path(1, 0).read_bytes()).decode(), "depth_scale": scale}
            r = c.post("/v1/estimate", json={"frame": frame, "objects": [mid], "config": CONFIG})
            assert r.status_code == 429 and int(r.headers["retry-after"]) >= 1, r.text
            c.delete(f"/v1/jobs/{jid}")
    finally:
        stop_server(proc)


def test_a_frame_that_keeps_killing_the_server_is_failed_not_retried_forever(tmp_path):
    """Every start of a frame is counted in the store before it runs; a frame started MAX_ATTEMPTS
    times without a result (each start took the server down) is recorded as failed, and the
    job goes on with the next frame."""
    from server.jobs import MAX_ATTEMPTS, JobStore, Worker

    store = JobStore(tmp_path)
    jid = store.create({"config": {}}, [{"n": 0}, {"n": 1}])
    for _ in range(MAX_ATTEMPTS):  # three servers died in frame 0
        store.begin_attempt(jid, 0)
    ran = []

    def run_frame(spec, frame, emit):
        ran.append(frame["n"])
        emit("incumbent", {"cost": 0.5})
        return {"n": frame["n"]}

    w = Worker(store, run_frame, poll=0.05)
    w.start()
    try:
        for _ in range(200):
            if store.get(jid)["state"] == "done":
                break
            time.sleep(0.05)
    finally:
        w.stop()
    assert ran == [1]
    res = {r["frame"]: r for r in store.results(jid)}
    assert not res[0]["ok"] and "stopped 3 times" in res[0]["error"]["message"]
    assert res[1]["ok"] and res[1]["n"] == 1
    assert [(e["frame"], e["kind"], e["data"]) for e in store.events(jid)] == [(1, "incumbent", {"cost": 0.5})]


def test_scoring_jobs_give_the_scorers_costs(data_dir):
    """A scoring job of a BOP folder scores every image's ground-truth poses (each object alone),
    one of uploaded frames scores their candidates (with a parent): per candidate the costs and
    counts of the library's Scorer on the same frame, models and poses; CSV: one row each."""
    import base64
    import io

    import numpy as np

    from perch_jax.data.bop import BopDataset
    from perch_jax.scoring.scorer import Placement, Scorer, ScoreRequest, edge_cost

    ds = BopDataset(data_dir / "bench")
    proc, url = start_server(data_dir)
    try:
        with httpx.Client(base_url=url, timeout=60) as c:
            r = c.post("/v1/jobs", json={"kind": "score", "bop": "bench", "score": {"clutter": True, "alpha": 0.5}})
            assert r.status_code == 201, r.text
            jid = r.json()["id"]
            gts = ds.ground_truth(1, 0)
            g0, g1 = gts[0], gts[1]
            mids = {}
            for g in gts:
                mi = ds.model_info(g.obj_id)
                mids[g.obj_id] = c.post(
                    "/v1/models", files={"file": (mi.path.name, mi.path.read_bytes())}, data={"units": mi.units}
                ).json()["id"]
            rng = np.random.default_rng(1)
            poses = np.repeat(g1.pose[None], 20, 0)
            poses[1:, :3, 3] += rng.normal(0, 0.02, (19, 3))
            b = io.BytesIO()
            np.save(b, poses)
            cam, scale = ds.camera(1, 0)
            k = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width, "height": cam.height}
            frame = {"intrinsics": k, "depth_png": base64.b64encode(ds.depth_path(1, 0).read_bytes()).decode(), "depth_scale": scale}
            sf = {
                "frame": frame, "model_ids": [mids[g1.obj_id]], "poses": {"format": "npy", "data": base64.b64encode(b.getvalue()).decode()},
                "parent": [{"model_id": mids[g0.obj_id], "pose": g0.pose.reshape(-1).tolist()}], "scene_id": 1,
            }  # fmt: skip
            up = c.post("/v1/jobs", json={"kind": "score", "score_frames": [sf]})
            assert up.status_code == 201, up.text
            bad = c.post("/v1/jobs", json={"kind": "score", "frames": []})
            assert bad.status_code == 422 and bad.json()["field"] == "bop"
            done = [_wait(c, j, lambda x: x["state"] in ("done", "failed"), 600) for j in (jid, up.json()["id"])]
            assert [d["state"] for d in done] == ["done", "done"] and done[0]["frames"] == len(ds.scene_ids())
            res = c.get(f"/v1/jobs/{jid}/result").json()["frames"]
            res_up = c.get(f"/v1/jobs/{up.json()['id']}/result").json()["frames"][0]
            csv = c.get(f"/v1/jobs/{jid}/result", headers={"Accept": "text/csv"}).text.strip().splitlines()
    finally:
        stop_server(proc)
    assert csv[0] == "scene_id,im_id,index,model_id,cost" and len(csv) == 1 + sum(len(f["cost"]) for f in res)
    for f in res:  # the truth of each object alone
        sc = Scorer()
        h = sc.add_scene(ds.observation(f["scene_id"], f["im_id"]))
        for g, oid in zip(ds.ground_truth(f["scene_id"], f["im_id"]), f["obj_ids"]):
            assert g.obj_id == oid
            sc.add_model(ds.load_model(oid), f"obj_{oid:06d}")
        ref = sc.score(
            ScoreRequest(
                h,
                [f"obj_{o:06d}" for o in f["obj_ids"]],
                np.stack([g.pose for g in ds.ground_truth(f["scene_id"], f["im_id"])]),
                clutter=True,
            )
        )
        for key, v in ref.counts.items():
            assert f["counts"][key] == v.tolist(), key
        np.testing.assert_allclose(f["cost"], edge_cost(ref.counts, alpha=0.5, normalize=True, n_observed=ref.n_observed), rtol=1e-6)
    sc = Scorer()
    h = sc.add_scene(ds.observation(1, 0))
    for g in (g0, g1):
        sc.add_model(ds.load_model(g.obj_id), mids[g.obj_id])
    ref = sc.score(ScoreRequest(h, mids[g1.obj_id], poses, [Placement.of(mids[g0.obj_id], g0.pose)], clutter=True))
    for key, v in ref.counts.items():
        assert res_up["counts"][key] == v.tolist(), key
    assert res_up["model_ids"] == [mids[g1.obj_id]] * 20
