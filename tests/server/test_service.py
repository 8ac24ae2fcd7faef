"""The service behind a real uvicorn server on loopback: models, frames, scoring and estimation
over HTTP against the library run in process on the same inputs (the reference), and the errors
a client gets for bad input."""

from __future__ import annotations

import base64
import time

import numpy as np
import pytest

from tests.server.conftest import start_server, stop_server

httpx = pytest.importorskip("httpx")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    proc, url = start_server(tmp_path_factory.mktemp("perch-data"), PERCH_JAX_MAX_REQUEST_BYTES=8 << 20)
    yield url
    stop_server(proc)


@pytest.fixture(scope="module")
def bop(tmp_path_factory):
    """One synthetic frame of three demo objects (perch-jax synth's generator), BOP layout."""
    from perch_jax.data.bop import BopDataset
    from perch_jax.data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("service-scene")
    generate(root, SynthConfig(scenes=1, objects=(3, 3), clutter=(1, 1), models="demo", seed=3, wall_probability=0.0))
    return BopDataset(root)


@pytest.fixture(scope="module")
def uploaded(server, bop):
    """obj_id -> the server's model info, each demo mesh uploaded once."""
    out = {}
    with httpx.Client(base_url=server, timeout=300) as c:
        for g in bop.ground_truth(1, 0):
            mi = bop.model_info(g.obj_id)
            sym = mi.symmetry.spec()
            r = c.post(
                "/v1/models", files={"file": (mi.path.name, mi.path.read_bytes())},
                data={"name": f"obj{g.obj_id}", "units": mi.units, "symmetry": sym},
            )  # fmt: skip
            assert r.status_code == 201, r.text
            out[g.obj_id] = r.json() | {"symmetry_spec": sym}
    return out


def _frame(bop) -> dict:
    cam, scale = bop.camera(1, 0)
    png = bop.depth_path(1, 0).read_bytes()
    k = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width, "height": cam.height}
    return {"intrinsics": k, "depth_png": base64.b64encode(png).decode(), "depth_scale": scale}


def _local_model(bop, obj_id, info):
    from perch_jax.geometry.models import load_model

    mi = bop.model_info(obj_id)
    return load_model(mi.path, units=mi.units, name=info["id"], symmetry=info["symmetry_spec"])


def test_openapi_lists_the_routes(server):
    spec = httpx.get(server + "/openapi.json").json()
    for route in ("/v1/health", "/v1/models", "/v1/models/{model_id}", "/v1/scenes", "/v1/score", "/v1/estimate"):
        assert route in spec["paths"], route
    h = httpx.get(server + "/v1/health").json()
    assert h["status"] == "ok" and h["backend"] == "cpu" and h["devices"]


def test_models_are_content_addressed(server, bop, uploaded):
    g = bop.ground_truth(1, 0)[0]
    mi = bop.model_info(g.obj_id)
    with httpx.Client(base_url=server, timeout=300) as c:
        again = c.post(
            "/v1/models",
            files={"file": (mi.path.name, mi.path.read_bytes())},
            data={"units": mi.units, "symmetry": uploaded[g.obj_id]["symmetry_spec"]},
        )
        assert again.json()["id"] == uploaded[g.obj_id]["id"]  # the same bytes and options: the same model
        listed = {m["id"] for m in c.get("/v1/models").json()}
        assert {u["id"] for u in uploaded.values()} <= listed
        one = c.get(f"/v1/models/{uploaded[g.obj_id]['id']}").json()
        assert one["units"] == mi.units and one["diameter_m"] == pytest.approx(mi.diameter, rel=0.02)
        # another unit makes another model; deleting it leaves the first
        other = c.post("/v1/models", files={"file": (mi.path.name, mi.path.read_bytes())}, data={"units": "m"})
        assert other.status_code in (201, 422)
        if other.status_code == 201:
            oid = other.json()["id"]
            assert oid != uploaded[g.obj_id]["id"]
            assert c.delete(f"/v1/models/{oid}").status_code == 204
            assert c.get(f"/v1/models/{oid}").status_code == 404
        assert c.get(f"/v1/models/{uploaded[g.obj_id]['id']}").status_code == 200


def test_bad_input_is_a_4xx_naming_the_field(server, bop, uploaded):
    frame = _frame(bop)
    with httpx.Client(base_url=server, timeout=60) as c:

        def err(r, status, field):
            assert r.status_code == status, r.text
            assert r.json()["field"].startswith(field), r.json()

        mi = bop.model_info(bop.ground_truth(1, 0)[0].obj_id)
        for faces in ("\u00b3", "12a", "-5"):  # a superscript 3 is a digit to str.isdigit, not to int()
            r = c.post("/v1/models", files={"file": (mi.path.name, mi.path.read_bytes())}, data={"render_faces": faces})
            err(r, 422, "render_faces")
        wrong = dict(frame, intrinsics=dict(frame["intrinsics"], width=200))
        err(c.post("/v1/scenes", json=wrong), 422, "frame.intrinsics")  # principal point outside a 200 px image
        small = dict(frame, intrinsics=dict(frame["intrinsics"], width=320, cx=160.0))
        err(c.post("/v1/scenes", json=small), 422, "frame.depth_png")  # the PNG is 640 wide
        err(c.post("/v1/scenes", json=dict(frame, depth_png="not base64!")), 422, "frame.depth_png")
        nan = np.full((frame["intrinsics"]["height"], frame["intrinsics"]["width"]), np.nan, np.float32)
        arr = {"dtype": "float32", "shape": list(nan.shape), "data": base64.b64encode(nan.tobytes()).decode()}
        err(c.post("/v1/scenes", json={"intrinsics": frame["intrinsics"], "depth": arr}), 422, "frame.depth")
        err(c.post("/v1/scenes", json={"intrinsics": frame["intrinsics"], "depth": dict(arr, shape=[2, 2])}), 422, "frame.depth.data")
        err(c.post("/v1/scenes", json=dict(frame, depth_scale=-1)), 422, "frame.depth_scale")
        err(c.post("/v1/estimate", json={"frame": frame, "objects": ["m-0000000000000000"]}), 404, "model_id")
        err(c.post("/v1/estimate", json={"frame": frame, "objects": [uploaded[1]["id"]], "config": {"w": 0.5}}), 422, "w")
        err(
            c.post("/v1/estimate", json={"frame": frame, "objects": [uploaded[1]["id"]], "config": {"time_limit": 1e6}}),
            422,
            "config.time_limit",
        )
        err(c.post("/v1/score", json={"scene_id": "s-nope", "model_ids": ["x"], "poses": arr}), 404, "scene_id")
        err(c.post("/v1/models", files={"file": ("a.txt", b"hello")}), 422, "file")
        err(c.post("/v1/models", files={"file": ("a.ply", b"ply\nformat ascii 1.0\nend_header\n")}), 422, "model")
        assert c.get("/v1/models/..%2F..%2Fetc").status_code == 404  # no path tricks
        err(c.get("/v1/models/m-.."), 404, "model_id")
        assert c.get("/v1/nothing-here").json()["message"] == "Not Found"
        big = c.post("/v1/scenes", content=b"x" * (9 << 20), headers={"content-type": "application/json"})
        assert big.status_code == 413 and big.json()["field"] == "body"

        def chunks():  # no Content-Length: a chunked body is capped as it is read
            for _ in range(9):
                yield b"x" * (1 << 20)

        big = c.post("/v1/scenes", content=chunks(), headers={"content-type": "application/json"})
        assert big.status_code == 413 and big.json()["field"] == "body"


def test_an_api_key_guards_every_v1_route(tmp_path):
    proc, url = start_server(tmp_path, PERCH_JAX_API_KEY="s3cret")
    try:
        assert httpx.get(url + "/v1/health").status_code == 401
        r = httpx.get(url + "/v1/models", headers={"X-API-Key": "s3cre"})
        assert r.status_code == 401 and r.json()["field"] == "X-API-Key"
        assert httpx.get(url + "/v1/models", headers={"X-API-Key": "s3cret"}).json() == []
        assert httpx.get(url + "/healthz").status_code == 200  # the liveness probe needs no key
    finally:
        stop_server(proc)


def test_score_over_http_equals_in_process_scoring(server, bop, uploaded):
    """A successor batch scored by /v1/score: the same counts as the library's Scorer on the same
    frame, models and poses (the truth of every object and random poses near it, with a parent)."""
    from perch_jax.scoring.scorer import Placement, Scorer, ScoreRequest

    gts = bop.ground_truth(1, 0)
    rng = np.random.default_rng(0)
    g0, g1 = gts[0], gts[1]
    poses = np.repeat(g1.pose[None], 64, 0)
    poses[1:, :3, 3] += rng.normal(0, 0.02, (63, 3))
    mid1, mid0 = uploaded[g1.obj_id]["id"], uploaded[g0.obj_id]["id"]
    with httpx.Client(base_url=server, timeout=300) as c:
        sid = c.post("/v1/scenes", json=_frame(bop))
        assert sid.status_code == 201, sid.text
        body = {
            "scene_id": sid.json()["id"], "model_ids": [mid1],
            "poses": {"format": "npy", "data": base64.b64encode(_npy(poses)).decode()},
            "parent": [{"model_id": mid0, "pose": g0.pose.reshape(-1).tolist()}], "clutter": True,
        }  # fmt: skip
        r = c.post("/v1/score", json=body)
        assert r.status_code == 200, r.text
    from server.arrays import decode
    from server.schemas import ArrayPayload

    got = {k: decode(ArrayPayload(**v), k, 1 << 20) for k, v in r.json()["counts"].items()}
    sc = Scorer()
    for g in (g0, g1):
        sc.add_model(_local_model(bop, g.obj_id, uploaded[g.obj_id]))
    h = sc.add_scene(bop.observation(1, 0), delta=0.005, scoring_width=160)
    ref = sc.score(ScoreRequest(h, mid1, poses, [Placement.of(mid0, g0.pose)], clutter=True))
    for k, v in ref.counts.items():
        np.testing.assert_array_equal(got[k], v, err_msg=k)
    assert got["n_r"][0] > 0

    # the SDK, sync and async (four concurrent requests), decodes the same counts
    import asyncio

    from perch_jax_client import AsyncClient, Client

    parent = [(mid0, g0.pose)]
    with Client(server) as c:
        one = c.score(sid.json()["id"], mid1, poses, parent, clutter=True)

    async def many():
        async with AsyncClient(server) as ac:
            health = await ac.health()
            out = await asyncio.gather(*(ac.score(sid.json()["id"], mid1, poses, parent, clutter=True) for _ in range(4)))
            return health, out

    health, out = asyncio.run(many())
    assert health["status"] == "ok"
    for r in [one, *out]:
        for k, v in ref.counts.items():
            np.testing.assert_array_equal(r["counts"][k], v, err_msg=k)


def _npy(a) -> bytes:
    import io

    b = io.BytesIO()
    np.save(b, a)
    return b.getvalue()


def test_estimate_cli_over_the_service_gives_the_local_answer(server, bop, uploaded, tmp_path, capsys):
    """``perch-jax estimate --server`` (models and frame uploaded, estimated there) and
    ``--remote-scorer`` (the search here, its scoring there) write the same BOP results, poses to
    the printed digit, as ``perch-jax estimate`` here, with an expansion
    budget (reproducible); the service counts the request in /metrics."""
    import csv

    from perch_jax.cli.main import main

    base = ["estimate", "--bop", str(bop.root), "--scene-id", "1", "--im-id", "0", "--max-expansions", "20", "--grid-step", "0.08"]
    base += ["--yaw-step", "45", "--time-limit", "300"]
    assert main([*base, "--out", str(tmp_path / "local.csv")]) == 0
    assert main([*base, "--out", str(tmp_path / "remote.csv"), "--server", server]) == 0
    assert main([*base, "--out", str(tmp_path / "scorer.csv"), "--remote-scorer", server]) == 0  # search here, scoring there
    rows = [list(csv.reader(open(tmp_path / f"{w}.csv"))) for w in ("local", "remote", "scorer")]
    assert rows[0][0] == rows[1][0] == rows[2][0] and len(rows[0]) == len(rows[1]) == len(rows[2]) > 1
    for a, b, c in zip(rows[0][1:], rows[1][1:], rows[2][1:]):
        assert a[:6] == b[:6] == c[:6]  # scene, image, object, score, R, t; not the time
    text = httpx.get(server + "/metrics").text
    assert 'perch_requests_total{route="/v1/estimate",status="200"}' in text
    # an unreachable server and a bad option are errors naming what is wrong, not tracebacks
    capsys.readouterr()
    assert main([*base, "--out", str(tmp_path / "x.csv"), "--server", "http://127.0.0.1:9"]) == 1
    assert "error: server:" in capsys.readouterr().err
    assert main([*base, "--out", str(tmp_path / "x.csv"), "--remote-scorer", "http://127.0.0.1:9"]) == 1
    assert "error: server:" in capsys.readouterr().err
    assert main([*base[:-2], "--time-limit", "100000", "--out", str(tmp_path / "x.csv"), "--server", server]) == 2
    assert "config.time_limit" in capsys.readouterr().err


def test_remote_scorer_runs_the_search_here_and_the_scoring_there(server, bop):
    """perch_jax.estimate(..., scorer=RemoteScorer(url)): the search loop in this process, every
    scoring call (rendering, cost terms, ICP) on the server; the same answer as in-process."""
    from perch_jax_client import RemoteScorer

    from perch_jax import EstimatorConfig, estimate

    gts = bop.ground_truth(1, 0)
    models = [bop.load_model(g.obj_id) for g in gts]
    cfg = EstimatorConfig(time_limit=None, max_expansions=15, grid_step=0.08, yaw_step_deg=45, polish=False)
    local = estimate(bop.observation(1, 0), models, cfg)
    with RemoteScorer(server) as rs:
        remote = estimate(bop.observation(1, 0), models, cfg, scorer=rs)
        assert rs.calls > 10
    assert remote.status == local.status and remote.cost == pytest.approx(local.cost, abs=1e-12)
    assert [o.model for o in remote.objects] == [o.model for o in local.objects]
    for a, b in zip(remote.objects, local.objects):
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-12)
    np.testing.assert_array_equal(remote.depth, local.depth)


def test_remote_scorer_runs_ransac_tree_too(server, bop):
    """RANSAC-Tree through RemoteScorer (its candidate sets, subsets and the ICP of ``ransac_icp``
    all on the server) and in process, with the same drawn matches and seed: the same poses and
    cost; and the existence search (``edge_search`` "lazy-wa") the same way."""
    from perch_jax_client import RemoteScorer

    from perch_jax import EstimatorConfig, estimate
    from perch_jax.estimation.correspondences import drawn_from_truth
    from perch_jax.geometry.volume import sample_surface

    gts = bop.ground_truth(1, 0)
    models = [bop.load_model(g.obj_id) for g in gts]
    obs = bop.observation(1, 0)
    cloud = obs.camera.backproject(obs.depth)[obs.depth > 0]
    rng = np.random.default_rng(4)
    corr = [
        drawn_from_truth(m.name, sample_surface(m.mesh, 300, np.random.default_rng(1))[0], g.pose, 40, 0.6, rng, scene_points=cloud)
        for m, g in zip(models, gts)
    ]
    for extra in ({"ransac_icp": True}, {"edge_search": "lazy-wa"}):
        cfg = EstimatorConfig(method="ransac-tree", time_limit=None, ransac_episodes=2, ransac_trials=100, **extra)
        local = estimate(obs, models, cfg, correspondences=corr)
        with RemoteScorer(server) as rs:
            remote = estimate(obs, models, cfg, correspondences=corr, scorer=rs)
            assert rs.calls > 5
        assert remote.cost == pytest.approx(local.cost, abs=1e-9) and len(remote.objects) == len(local.objects), extra
        for a, b in zip(remote.objects, local.objects):
            assert a.model == b.model
            np.testing.assert_allclose(a.pose, b.pose, atol=1e-6)


def test_ransac_tree_over_http_and_the_cli_take_given_correspondences(server, bop, uploaded, tmp_path):
    """``method: ransac-tree`` with matches in the request gives, over HTTP, the very poses of the
    same call in process (same seed, no time limit reached); ``perch-jax estimate --method
    ransac-tree --correspondences FILE`` writes a result row per object; a job frame uploaded
    with the same matches gets the same poses; a match for a model not in the request is a 422
    naming the field."""
    import json

    from perch_jax import EstimatorConfig, estimate
    from perch_jax.cli.main import main
    from perch_jax.estimation.correspondences import drawn_from_truth
    from perch_jax.geometry.volume import sample_surface

    gts = bop.ground_truth(1, 0)
    obs = bop.observation(1, 0)
    cloud = obs.camera.backproject(obs.depth)[obs.depth > 0]
    rng = np.random.default_rng(0)
    local = {g.obj_id: _local_model(bop, g.obj_id, uploaded[g.obj_id]) for g in gts}
    corr = [
        drawn_from_truth(
            local[g.obj_id].name,
            sample_surface(local[g.obj_id].mesh, 300, np.random.default_rng(1))[0],
            g.pose,
            40,
            0.6,
            rng,
            scene_points=cloud,
        )
        for g in gts
    ]
    wire = [{"model": c.model, "model_points": c.model_points.tolist(), "scene_points": c.scene_points.tolist()} for c in corr]
    opts = {"method": "ransac-tree", "time_limit": 300, "ransac_episodes": 2, "ransac_trials": 100}
    body = {"frame": _frame(bop), "objects": [uploaded[g.obj_id]["id"] for g in gts], "config": opts, "correspondences": wire}
    with httpx.Client(base_url=server, timeout=600) as c:
        r = c.post("/v1/estimate", json=body)
        assert r.status_code == 200, r.text
        got = r.json()
        bad = dict(body, correspondences=[dict(wire[0], model="m-0000000000000000")])
        e = c.post("/v1/estimate", json=bad)
        assert e.status_code == 422 and e.json()["field"].startswith("correspondences"), e.text
        # the same frame and matches as a job's uploaded frame: the same poses
        r = c.post("/v1/jobs", json={"frames": [{k: body[k] for k in ("frame", "objects", "correspondences")}], "config": opts})
        assert r.status_code == 201, r.text
        jid, t0 = r.json()["id"], time.time()
        while c.get(f"/v1/jobs/{jid}").json()["state"] not in ("done", "failed") and time.time() - t0 < 600:
            time.sleep(0.5)
        job = c.get(f"/v1/jobs/{jid}/result").json()["frames"]
        assert job[0]["ok"], job
        for a, b in zip(job[0]["result"]["objects"], got["objects"]):
            assert a["model"] == b["model"] and np.allclose(a["pose"], b["pose"], atol=1e-6)
    mine = estimate(obs, [local[g.obj_id] for g in gts], EstimatorConfig(**opts), correspondences=corr)
    assert got["method"] == "ransac-tree" and len(got["objects"]) == len(mine.objects) == len(gts)
    for a, b in zip(got["objects"], mine.objects):
        assert a["model"] == b.model and np.allclose(a["pose"], b.pose, atol=1e-6)
    assert got["stats"]["pac"]["bound"] == pytest.approx(mine.stats["pac"]["bound"])
    f = tmp_path / "corr.json"
    f.write_text(json.dumps([dict(w, model=g.obj_id) for w, g in zip(wire, gts)]))
    out = tmp_path / "rt.csv"
    args = ["estimate", "--bop", str(bop.root), "--scene-id", "1", "--im-id", "0", "--method", "ransac-tree", "--correspondences", str(f)]
    assert main([*args, "--time-limit", "300", "--out", str(out)]) == 0
    assert len(out.read_text().strip().splitlines()) == 1 + len(gts)
