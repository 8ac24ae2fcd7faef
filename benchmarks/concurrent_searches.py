"""Many searches on one device: N concurrent estimates with their scoring coalesced by a shared
scoring.device.Device, against the same N estimates on devices of their own (concurrent, nothing
coalesced) and one after another, side by side in one process.

    python benchmarks/concurrent_searches.py [--searches 16] [--frames synth|real] [--config JSON] [--json out.json]

Frames: ``synth`` (default) two 320x240 frames of two demo objects from perch-jax synth's
generator; ``real`` YCB-Video scenes 1 and 2 of ../shared/real. Searches take the frames in
turn. The default config is cheap and reproducible (coarse grid, no polish, an expansion budget
far inside the time limit), so every mode must give the same answers, which the script checks.
Each mode runs after one warm-up estimate per frame (compilation of the sequential shapes
excluded); the modes take turns for ``--rounds`` rounds and the last round is reported (the
shared mode's first round also compiles the coalesced shapes, as a fresh service does; every
round is listed). Reported: wall seconds per mode, estimates per second, and the shared
device's calls (how many served several searches, the largest).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CONFIG = {"time_limit": 600, "max_expansions": 30, "grid_step": 0.08, "yaw_step_deg": 45, "polish": False}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--searches", type=int, default=16)
    p.add_argument("--frames", choices=["synth", "real"], default="synth")
    p.add_argument("--config", default=json.dumps(CONFIG))
    p.add_argument("--wait", type=float, default=0.002, help="the shared device's max_wait (s)")
    p.add_argument("--rounds", type=int, default=2, help="rounds of each mode (the last is reported: warm)")
    p.add_argument("--json")
    a = p.parse_args()
    from perch_jax import EstimatorConfig, estimate
    from perch_jax.data.bop import BopDataset
    from perch_jax.scoring.device import Device
    from perch_jax.scoring.scorer import Scorer

    if a.frames == "real":
        ds = BopDataset(ROOT.parent / "shared" / "real" / "ycbv")
        images = [(1, ds.image_ids(1)[0]), (2, ds.image_ids(2)[0])]
    else:
        from perch_jax.data.synth import SynthConfig, generate

        root = pathlib.Path(tempfile.mkdtemp()) / "bench"
        generate(
            root, SynthConfig(scenes=2, objects=(2, 2), clutter=(0, 0), models="demo", seed=5, wall_probability=0.0, width=320, height=240)
        )
        ds = BopDataset(root)
        images = [(s, i) for s in ds.scene_ids() for i in ds.image_ids(s)]
    cfg = EstimatorConfig(**json.loads(a.config))
    models = {}
    frames = []
    for s, i in images:
        objs = []
        for g in ds.ground_truth(s, i):
            if g.obj_id not in models:
                models[g.obj_id] = ds.load_model(g.obj_id)
            objs.append(models[g.obj_id])
        frames.append((ds.observation(s, i), objs))

    def one(k, scorer):
        obs, objs = frames[k % len(frames)]
        r = estimate(obs, objs, cfg, scorer=scorer)
        return [(o.model, o.pose.round(9).tolist(), o.cost) for o in r.objects], r.cost

    for k in range(len(frames)):  # warm-up: the sequential shapes compiled
        one(k, Scorer())
    out = {"searches": a.searches, "frames": a.frames, "config": json.loads(a.config), "max_wait": a.wait}
    answers = {}

    rounds = {"sequential": [], "own_devices": [], "shared_device": []}
    dev = Device(max_wait=a.wait)

    def threaded(make):
        res = [None] * a.searches

        def go(k):
            res[k] = one(k, make())

        ts = [threading.Thread(target=go, args=(k,)) for k in range(a.searches)]
        t = time.perf_counter()
        for x in ts:
            x.start()
        for x in ts:
            x.join()
        return res, time.perf_counter() - t

    for _ in range(a.rounds):
        t0 = time.perf_counter()
        answers["sequential"] = [one(k, Scorer()) for k in range(a.searches)]
        rounds["sequential"].append(time.perf_counter() - t0)
        answers["own_devices"], t = threaded(Scorer)
        rounds["own_devices"].append(t)
        answers["shared_device"], t = threaded(lambda: Scorer(device=dev))  # one Device across rounds, as in a service
        rounds["shared_device"].append(t)
    for m, ts in rounds.items():
        out[m + "_s"] = ts[-1]
        out[m + "_rounds_s"] = [round(t, 2) for t in ts]
    out["device"] = dict(dev.stats)
    out["same_answers"] = all(answers[m] == answers["sequential"] for m in answers)
    for m in ("sequential", "own_devices", "shared_device"):
        out[m + "_per_s"] = a.searches / out[m + "_s"]
    out["shared_over_own"] = out["own_devices_s"] / out["shared_device_s"]
    out["shared_over_sequential"] = out["sequential_s"] / out["shared_device_s"]
    print(json.dumps(out, indent=1))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(out, indent=1))
    return 0 if out["same_answers"] else 1


if __name__ == "__main__":
    sys.exit(main())
