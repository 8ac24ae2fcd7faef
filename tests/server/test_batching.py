"""One device, many searches, on a real uvicorn: 16 concurrent estimate requests get the answers
of sequential ones, and their scoring shared device calls larger than any one search's call."""

from __future__ import annotations

import base64
import concurrent.futures
import re

import pytest

from tests.server.conftest import start_server, stop_server

httpx = pytest.importorskip("httpx")

# cheap and reproducible: a coarse grid, no polish, an expansion budget far inside the time limit,
# no re-ordering moves (they run to their end under this limit: the call took 51 s with them, 30-40 s without)
CONFIG = {
    "time_limit": 600,
    "max_expansions": 5,
    "grid_step": 0.08,
    "yaw_step_deg": 45,
    "polish": False,
    "icp": False,
    "root_keep": 100,
    "reorder": False,
}


def _gauge(text: str, name: str, kind: str) -> float:
    m = re.search(rf'^{name}{{kind="{kind}"}} (\S+)$', text, re.M)
    return float(m.group(1)) if m else 0.0


def test_sixteen_concurrent_estimates_answer_as_sequential_ones_and_share_device_calls(synth_bench, tmp_path):
    from perch_jax.data.bop import BopDataset

    ds = BopDataset(synth_bench)
    proc, url = start_server(tmp_path / "data", PERCH_JAX_MAX_RUNNING=16, PERCH_JAX_BATCH_WAIT=0.05)
    try:
        with httpx.Client(base_url=url, timeout=900) as c:
            requests = []
            for s, i in [(sid, im) for sid in ds.scene_ids() for im in ds.image_ids(sid)]:
                objs = []
                for g in ds.ground_truth(s, i):
                    mi = ds.model_info(g.obj_id)
                    r = c.post("/v1/models", files={"file": (mi.path.name, mi.path.read_bytes())}, data={"units": mi.units})
                    objs.append(r.json()["id"])
                cam, scale = ds.camera(s, i)
                k = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width, "height": cam.height}
                frame = {"intrinsics": k, "depth_png": base64.b64encode(ds.depth_path(s, i).read_bytes()).decode(), "depth_scale": scale}
                requests.append({"frame": frame, "objects": objs, "config": CONFIG})
            assert len(requests) == 2
            sequential = []
            for req in requests:
                r = c.post("/v1/estimate", json=req)
                assert r.status_code == 200, r.text
                sequential.append(r.json())
            m = c.get("/metrics").text
            largest_call = _gauge(m, "perch_scorer_largest_hypotheses", "call")
            assert largest_call > 0 and 'perch_scorer_device_calls_total{shared="yes"}' not in m  # one search at a time

            def post(k):
                with httpx.Client(base_url=url, timeout=900) as cc:
                    return k, cc.post("/v1/estimate", json=requests[k % 2])

            with concurrent.futures.ThreadPoolExecutor(16) as pool:
                answers = list(pool.map(post, range(16)))
            for k, r in answers:
                assert r.status_code == 200, r.text
                got, want = r.json(), sequential[k % 2]
                assert got["objects"] == want["objects"], k  # the same poses, costs and not-founds
                assert got["cost"] == want["cost"] and got["status"] == want["status"]
            m = c.get("/metrics").text
            shared = re.search(r'^perch_scorer_device_calls_total\{shared="yes"\} (\S+)$', m, re.M)
            assert shared and float(shared.group(1)) > 0
            # device calls served several searches at once, larger than any one search's call
            assert _gauge(m, "perch_scorer_largest_hypotheses", "call") == largest_call  # the same calls as before
            assert _gauge(m, "perch_scorer_largest_hypotheses", "device") > largest_call
    finally:
        stop_server(proc)
