"""``perch-jax bench``: hypotheses scored per second, against the Open3D + NumPy baseline.

Every run builds a tabletop scene from object meshes (the YCB-V models in ../shared when present,
else the generated demo objects), renders it at 640x480 with the YCB-V camera, registers it at a
scoring resolution, and scores batches of single-object hypotheses (one model per batch, poses
on the table around the objects, like the successors of a search state): render plus the full
edge cost. The baseline does the same work in the same process, on the same scene and the same
hypotheses (perch_jax.scoring.baseline). Figures are hypotheses per second over all models; ``ratio`` is
ours over the baseline's.
"""

from __future__ import annotations

import math
import os
import platform
import resource
import sys
import time

import numpy as np

from perch_jax.geometry.models import find_ycbv
from perch_jax.scene.table import camera_poses, look_at_table

YCBV_K = (1066.778, 1067.487, 312.9869, 241.3109)


def load_bench_models(limit: int | None = None, render_faces: int = 1000):
    """(models, source): YCB-V models (metres) if available, else the generated demo objects."""
    from perch_jax.geometry.models import load_model
    from perch_jax.geometry.shapes import DEMO_OBJECTS, demo_symmetry, write_demo_objects

    d = find_ycbv()
    models = []
    if d is not None:
        paths = sorted(d.glob("*.ply"))
        if limit:
            # Spread the subset over the set (small and large objects alike).
            idx = np.linspace(0, len(paths) - 1, limit).round().astype(int)
            paths = [paths[i] for i in sorted(set(idx))]
        for p in paths:
            models.append(load_model(p, units="m", render_faces=render_faces))
        return models, f"ycbv ({d})"
    from perch_jax.geometry.models import cache_dir

    paths = write_demo_objects(cache_dir() / "demo-objects")
    names = list(DEMO_OBJECTS)[: limit or None]
    for n in names:
        models.append(load_model(paths[n], units="m", symmetry=demo_symmetry(n), render_faces=render_faces))
    return models, "generated demo objects"


def bench_scene(models, rng):
    """A 640x480 observation of up to 4 of the models on a table, and its camera-from-table.

    As in PERCH's setup, the table itself is already removed: the observation holds the objects.
    """
    from perch_jax.geometry.camera import Camera
    from perch_jax.geometry.render import render_full
    from perch_jax.scene.observation import make_observation

    cam = Camera(*YCBV_K, 640, 480)
    T_ct = look_at_table(0.8, 50.0)
    depth = np.full((480, 640), np.inf, np.float32)
    spots = [(-0.12, -0.05), (0.0, 0.06), (0.12, -0.03), (0.02, -0.12)]
    for m, (x, y) in zip(models[:4], spots):
        P = camera_poses(T_ct, m.resting.transforms, 0, x, y, rng.uniform(0, 2 * math.pi))
        d = render_full(m.render.meshlets, P, cam)[0]
        depth = np.minimum(depth, np.where(d > 0, d, np.inf))
    depth[~np.isfinite(depth)] = 0
    return make_observation(depth, cam), T_ct


def hypotheses(model, T_ct, n, rng) -> np.ndarray:
    """(n, 4, 4) camera-from-model poses of ``model`` on the table within the scene's region."""
    rests = rng.choice(len(model.resting), size=n, p=model.resting.probabilities)
    P = camera_poses(
        T_ct, model.resting.transforms, rests, rng.uniform(-0.18, 0.18, n), rng.uniform(-0.16, 0.12, n), rng.uniform(0, 2 * math.pi, n)
    )
    return P.astype(np.float32)


def _timed(fn, min_seconds: float, max_reps: int = 50):
    reps, t0 = 0, time.perf_counter()
    while True:
        fn()
        reps += 1
        dt = time.perf_counter() - t0
        if dt >= min_seconds or reps >= max_reps:
            return dt / reps


def peak_rss_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 1024 if sys.platform != "darwin" else r / 2**20


QUICK = {"models": 4, "batches": {(160, 120): [64, 1024], (320, 240): [256]}}
FULL = {"models": 12, "batches": {(160, 120): [64, 256, 1024, 4096], (320, 240): [64, 1024]}}


def run(quick: bool = False, resolutions=None, batches=None, n_models=None, baseline: bool = True, progress=None, seed: int = 0) -> dict:
    """Run the benchmark and return the report (see the module docstring).

    Our scorer runs every configuration first and its peak RSS is read then; the baseline runs
    afterwards on the very same scenes and hypotheses, so ``peak_rss_mb`` is ours alone and
    ``peak_rss_with_baseline_mb`` the whole process.
    """
    import jax

    from perch_jax.scoring.scorer import Scorer, ScoreRequest

    say = progress or (lambda s: None)
    plan = QUICK if quick else FULL
    if resolutions:
        plan_b = {r: (batches or plan["batches"].get(r, [64, 1024])) for r in resolutions}
    else:
        plan_b = {r: (batches or b) for r, b in plan["batches"].items()}
    n_models = n_models or plan["models"]
    min_s = 0.6 if quick else 1.5
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    models, source = load_bench_models(n_models)
    say(f"models: {len(models)} from {source} ({time.perf_counter() - t0:.1f} s to load)")
    obs, T_ct = bench_scene(models, rng)
    scorer = Scorer()
    for m in models:
        scorer.add_model(m)
    rows, work = [], []
    compile_s = {}
    for (W, H), bs in plan_b.items():
        handle = scorer.add_scene(obs, scoring_width=W)
        sc = scorer.scene(handle)
        for B in bs:
            hyps = [hypotheses(m, T_ct, B, rng) for m in models]
            t = time.perf_counter()
            scorer.score(ScoreRequest(handle, models[0].name, hyps[0]))
            first = time.perf_counter() - t
            compile_s.setdefault(f"{W}x{H}", round(first, 2))
            for m, P in zip(models[1:], hyps[1:]):
                scorer.score(ScoreRequest(handle, m.name, P))

            def ours(handle=handle, hyps=hyps):
                for m, P in zip(models, hyps):
                    scorer.score(ScoreRequest(handle, m.name, P))

            t_ours = _timed(ours, min_s)
            row = {
                "resolution": f"{W}x{H}",
                "batch": B,
                "hypotheses_per_s": round(B * len(models) / t_ours, 1),
                "first_call_s": round(first, 2),
                "window_radius": list(sc.radius),
                "window_exact": sc.exact,
            }
            rows.append(row)
            work.append((row, sc, hyps))
            say(f"{W}x{H} batch {B:5d}: {row['hypotheses_per_s']:9.0f} hyp/s (radius {sc.radius})")
    rss_ours = peak_rss_mb()
    if baseline:
        from perch_jax.scoring.baseline import BaselineScorer

        bases = {}
        for row, sc, hyps in work:
            base = bases.get(sc.handle) or bases.setdefault(sc.handle, BaselineScorer({m.name: m for m in models}, sc))

            def theirs(base=base, hyps=hyps):
                for m, P in zip(models, hyps):
                    base.score(m.name, P)

            t_base = _timed(theirs, min_s, max_reps=1 if quick else 3)
            row["baseline_hypotheses_per_s"] = round(row["batch"] * len(models) / t_base, 1)
            row["ratio"] = round(row["hypotheses_per_s"] / row["baseline_hypotheses_per_s"], 2)
            say(
                f"{row['resolution']} batch {row['batch']:5d}: baseline {row['baseline_hypotheses_per_s']:8.0f} hyp/s  ratio {row['ratio']:.2f}"
            )
    first_res = next(iter(plan_b))
    default = next((r for r in rows if r["resolution"] == f"{first_res[0]}x{first_res[1]}" and r["batch"] == 1024), rows[-1])
    dev = jax.devices()[0]
    return {
        "hypotheses_per_s": default["hypotheses_per_s"],
        "baseline_hypotheses_per_s": default.get("baseline_hypotheses_per_s"),
        "ratio": default.get("ratio"),
        "resolution": default["resolution"],
        "batch": default["batch"],
        "faces": round(float(np.mean([len(m.render.faces) for m in models])), 1),
        "models": len(models),
        "model_source": source,
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "cpu_count": os.cpu_count(),
        "jax_version": jax.__version__,
        "python": platform.python_version(),
        "peak_rss_mb": round(rss_ours, 1),
        "peak_rss_with_baseline_mb": round(peak_rss_mb(), 1),
        "first_call_s": compile_s,
        "runs": rows,
        "quick": quick,
        "seconds": round(time.perf_counter() - t0, 1),
    }
