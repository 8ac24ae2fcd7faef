"""/v1/score over HTTP against the library's Scorer in process, side by side (issue 12's bar:
a 1024-hypothesis batch at 160x120 within 1.5x of in-process scoring).

    python benchmarks/service_score.py [--batch 1024] [--repeats 10] [--json out.json]

The frame is YCB-Video scene 2 of ../shared/real (or a synthetic one when it is absent), the
model its master chef can, uploaded to a real uvicorn on loopback; the poses are the truth moved
by a few centimetres. Both sides score the same poses against the same frame at the same
resolution; the figures are hypotheses per second over ``repeats`` requests after one warm-up
request each (compilation excluded). The HTTP figure includes encoding the poses (.npy, base64),
JSON, the loopback round trip and decoding the answer.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--json")
    a = p.parse_args()
    import httpx

    from perch_jax.data.bop import BopDataset
    from perch_jax.geometry.models import load_model
    from perch_jax.scoring.scorer import Scorer, ScoreRequest
    from tests.server.conftest import start_server, stop_server

    real = ROOT.parent / "shared" / "real" / "ycbv"
    tmp = pathlib.Path(tempfile.mkdtemp())
    if real.is_dir():
        ds, s, i, oid = BopDataset(real), 2, 0, 1
    else:
        from perch_jax.data.synth import SynthConfig, generate

        generate(tmp / "bop", SynthConfig(scenes=1, objects=(3, 3), models="demo", seed=3))
        ds, s, i = BopDataset(tmp / "bop"), 1, 0
        oid = ds.ground_truth(1, 0)[0].obj_id
    g = next(x for x in ds.ground_truth(s, i) if x.obj_id == oid)
    mi = ds.model_info(oid)
    rng = np.random.default_rng(0)
    poses = np.repeat(g.pose[None], a.batch, 0)
    poses[:, :3, 3] += rng.normal(0, 0.03, (a.batch, 3))
    cam, scale = ds.camera(s, i)
    frame = {
        "intrinsics": {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width, "height": cam.height},
        "depth_png": base64.b64encode(ds.depth_path(s, i).read_bytes()).decode(), "depth_scale": scale,
    }  # fmt: skip

    proc, url = start_server(tmp / "data", PERCH_JAX_MAX_REQUEST_BYTES=256 << 20)
    try:
        with httpx.Client(base_url=url, timeout=600) as c:
            mid = c.post(
                "/v1/models", files={"file": (mi.path.name, mi.path.read_bytes())}, data={"units": mi.units, "symmetry": mi.symmetry.spec()}
            ).json()["id"]
            sid = c.post("/v1/scenes", json=frame).json()["id"]

            def remote():
                b = io.BytesIO()
                np.save(b, poses)
                body = {
                    "scene_id": sid,
                    "model_ids": [mid],
                    "poses": {"format": "npy", "data": base64.b64encode(b.getvalue()).decode()},
                    "clutter": True,
                }
                r = c.post("/v1/score", json=body)
                r.raise_for_status()
                return np.frombuffer(base64.b64decode(r.json()["counts"]["j_r"]["data"]), "<i4")

            got = remote()
            t0 = time.perf_counter()
            for _ in range(a.repeats):
                remote()
            http = a.repeats * a.batch / (time.perf_counter() - t0)
    finally:
        stop_server(proc)

    sc = Scorer()
    sc.add_model(load_model(mi.path, units=mi.units, symmetry=mi.symmetry.spec(), name=mid))
    h = sc.add_scene(ds.observation(s, i), delta=0.005, scoring_width=160)
    ref = sc.score(ScoreRequest(h, mid, poses, clutter=True)).counts["j_r"]
    assert np.array_equal(got, ref), "HTTP and in-process counts differ"
    t0 = time.perf_counter()
    for _ in range(a.repeats):
        sc.score(ScoreRequest(h, mid, poses, clutter=True))
    local = a.repeats * a.batch / (time.perf_counter() - t0)
    out = {"batch": a.batch, "repeats": a.repeats, "resolution": "160x120", "http_hyp_per_s": round(http, 1), "in_process_hyp_per_s": round(local, 1),
           "in_process_over_http": round(local / http, 3), "frame": f"{ds.root.name} scene {s} image {i}", "model": mi.path.name}  # fmt: skip
    print(json.dumps(out))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
