"""``perch-jax demo``: the built-in demo on generated objects; needs no external data or service.

It builds a tabletop scene from the project's own demo objects, renders it with a YCB-V-like
camera, registers it with the scorer and scores, for every object, a grid of 3-DoF hypotheses on
the table around the scene. It prints, per object, the best-scoring hypothesis against the truth
and the scoring throughput, and writes ``observed.png`` and ``best.png`` (depth images).
"""

from __future__ import annotations

import math
import pathlib
import sys
import time

import numpy as np

from perch_jax.bench import YCBV_K


def depth_png(depth: np.ndarray, path, vmin=None, vmax=None) -> None:
    """Write a depth image as a colour PNG (turbo colormap; black = no depth)."""
    from matplotlib import colormaps
    from PIL import Image

    d = np.asarray(depth, float)
    valid = np.isfinite(d) & (d > 0)
    lo = vmin if vmin is not None else (d[valid].min() if valid.any() else 0)
    hi = vmax if vmax is not None else (d[valid].max() if valid.any() else 1)
    x = np.clip((d - lo) / max(hi - lo, 1e-9), 0, 1)
    rgb = (colormaps["turbo"](x)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    Image.fromarray(rgb).save(path)


def main(args) -> int:
    from perch_jax.camera import Camera
    from perch_jax.models import cache_dir, load_model
    from perch_jax.observation import make_observation
    from perch_jax.render import render_full
    from perch_jax.scorer import Placement, Scorer, ScoreRequest
    from perch_jax.shapes import demo_symmetry, write_demo_objects
    from perch_jax.table import camera_poses, look_at_table

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    t0 = time.perf_counter()
    names = ["box", "can", "mug"]
    paths = write_demo_objects(cache_dir() / "demo-objects", names)
    models = {n: load_model(paths[n], units="m", symmetry=demo_symmetry(n)) for n in names}
    print(
        f"models: {', '.join(f'{n} ({len(m.render.faces)} faces, {len(m.resting)} resting poses)' for n, m in models.items())}  [{time.perf_counter() - t0:.1f} s]"
    )
    cam = Camera(*YCBV_K, 640, 480)
    T_ct = look_at_table(0.75, 45.0)
    truth = {"box": (0, -0.09, 0.06, 0.4), "can": (0, 0.02, -0.05, 0.0), "mug": (0, 0.11, 0.03, 2.2)}
    depth = np.full((cam.height, cam.width), np.inf, np.float32)
    true_pose = {}
    for n, (k, x, y, yaw) in truth.items():
        P = camera_poses(T_ct, models[n].resting.transforms, k, x, y, yaw)[0]
        true_pose[n] = P
        d = render_full(models[n].render.meshlets, P[None], cam)[0]
        depth = np.minimum(depth, np.where(d > 0, d, np.inf))
    depth[~np.isfinite(depth)] = 0
    noisy = np.where(depth > 0, depth + rng.normal(0, 0.0015, depth.shape), 0).astype(np.float32)
    obs = make_observation(noisy, cam)
    scorer = Scorer()
    for m in models.values():
        scorer.add_model(m)
    scene = scorer.add_scene(obs)
    print(f"scene: {cam.width}x{cam.height} observed, scored at {scorer.scoring_camera(scene).width}x{scorer.scoring_camera(scene).height}")
    xs = np.arange(-0.2, 0.2001, 0.02)
    ys = np.arange(-0.14, 0.14001, 0.02)
    yaws = np.radians(np.arange(0, 360, 22.5))
    best = {}
    total, t_score = 0, 0.0
    print(f"{'object':8s} {'hypotheses':>10s} {'best cost':>9s} {'truth cost':>10s} {'error xy (cm)':>13s} {'error yaw (deg)':>15s}")
    for n, m in models.items():
        K, X, Y, A = np.meshgrid(np.arange(len(m.resting)), xs, ys, yaws, indexing="ij")
        P = camera_poses(T_ct, m.resting.transforms, K, X, Y, A)
        t = time.perf_counter()
        res = scorer.score(ScoreRequest(scene, n, P, clutter=True))
        t_score += time.perf_counter() - t
        total += len(P)
        cost = res.cost(alpha=0.5, normalize=True)
        i = int(np.argmin(cost))
        truth_cost = scorer.score(ScoreRequest(scene, n, true_pose[n][None], clutter=True)).cost(alpha=0.5, normalize=True)[0]
        k, x, y, yaw = truth[n]
        period = m.symmetry.yaw_period(m.resting.transforms[K.reshape(-1)[i]])
        dyaw = abs((A.reshape(-1)[i] - yaw + math.pi) % (2 * math.pi) - math.pi)
        if period == 0:
            dyaw = 0.0
        elif period < 2 * math.pi:
            dyaw = abs((A.reshape(-1)[i] - yaw + period / 2) % period - period / 2)
        dxy = math.hypot(X.reshape(-1)[i] - x, Y.reshape(-1)[i] - y)
        best[n] = P[i]
        print(f"{n:8s} {len(P):10d} {cost[i]:9.3f} {truth_cost:10.3f} {dxy * 100:13.1f} {math.degrees(dyaw):15.1f}")
    print(f"scored {total} hypotheses in {t_score:.2f} s ({total / t_score:.0f} hypotheses/s, compilation included)")
    recon = scorer.compose(scene, [Placement.of(n, P) for n, P in best.items()])
    sd = scorer.scoring_depth(scene)
    lo, hi = sd[sd > 0].min(), sd[sd > 0].max()
    depth_png(sd, out / "observed.png", lo, hi)
    depth_png(np.where(np.isfinite(recon), recon, 0), out / "best.png", lo, hi)
    ev = scorer.evaluate(scene, [Placement.of(n, P) for n, P in best.items()])
    print(f"best single-object hypotheses together: J_o = {ev['j_o']}, J_r = {ev['j_r']} of {ev['n_observed']} observed points")
    print(f"wrote {out / 'observed.png'} and {out / 'best.png'}  [{time.perf_counter() - t0:.1f} s]")
    return 0


if __name__ == "__main__":
    from perch_jax.cli import main as cli_main

    sys.exit(cli_main(["demo", *sys.argv[1:]]))
