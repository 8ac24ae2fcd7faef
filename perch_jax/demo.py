"""``perch-jax demo``: estimate a generated occluded scene end to end; needs no external data or service.

It writes a one-scene synthetic BOP dataset of the project's own demo objects (objects touching
and hiding each other, an unmodelled clutter object, Kinect-like depth noise), runs C-PERCH on it
exactly as ``perch-jax estimate`` would, prints every object's pose with its error against the
truth (ADD-S, table x-y and yaw) and writes ``observed_vs_reconstructed.png``: the observed
depth (objects on the table) beside the depth of the estimated scene.
"""

from __future__ import annotations

import json
import math
import pathlib
import sys
import time

import numpy as np


def depth_rgb(depth: np.ndarray, vmin=None, vmax=None) -> np.ndarray:
    """(H, W, 3) uint8 colour image of a depth map (turbo colormap; black = no depth)."""
    from matplotlib import colormaps

    d = np.asarray(depth, float)
    valid = np.isfinite(d) & (d > 0)
    lo = vmin if vmin is not None else (d[valid].min() if valid.any() else 0)
    hi = vmax if vmax is not None else (d[valid].max() if valid.any() else 1)
    x = np.clip((np.where(valid, d, lo) - lo) / max(hi - lo, 1e-9), 0, 1)
    rgb = (colormaps["turbo"](x)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def depth_png(depth: np.ndarray, path, vmin=None, vmax=None) -> None:
    """Write a depth image as a colour PNG (turbo colormap; black = no depth)."""
    from PIL import Image

    Image.fromarray(depth_rgb(depth, vmin, vmax)).save(path)


def side_by_side_png(left: np.ndarray, right: np.ndarray, path) -> None:
    """Two depth maps on one colour scale, side by side, with a 4-pixel white gap."""
    from PIL import Image

    both = np.concatenate([left[left > 0], right[np.isfinite(right) & (right > 0)]])
    lo, hi = (both.min(), both.max()) if both.size else (0, 1)
    gap = np.full((left.shape[0], 4, 3), 255, np.uint8)
    Image.fromarray(np.concatenate([depth_rgb(left, lo, hi), gap, depth_rgb(right, lo, hi)], 1)).save(path)


def main(args) -> int:
    from perch_jax import metrics as M
    from perch_jax.bop import BopDataset
    from perch_jax.estimate_cli import run_image
    from perch_jax.evaluate import model_points
    from perch_jax.perch import EstimatorConfig
    from perch_jax.synth import SynthConfig, generate

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    data = out / "scene"
    generate(data, SynthConfig(scenes=1, objects=(4, 4), clutter=(1, 1), models="demo", seed=args.seed, wall_probability=0.0))
    ds = BopDataset(data)
    gts = ds.ground_truth(1, 0)
    info = ds.models_info()
    print(f"scene: {len(gts)} demo objects and 1 unmodelled clutter object, Kinect-like noise  [{time.perf_counter() - t0:.1f} s]")
    ids = [g.obj_id for g in gts]
    cfg = EstimatorConfig(method="cperch", time_limit=args.time_limit)
    res, ests, dt = run_image(ds, 1, 0, ids, cfg, progress=say)
    print(f"C-PERCH: {res.status}, cost {res.cost:.3f} (within {res.bound:g}x of the best over the hypotheses), {dt:.1f} s")
    raw = json.loads((data / "models" / "models_info.json").read_text())
    names = {oid: ds.load_model(oid).name for oid in set(ids)}
    label = {oid: raw.get(str(oid), {}).get("name", names[oid]) for oid in set(ids)}
    by_model = {o.model: o for o in res.objects}
    print(f"{'object':8s} {'visible':>7s} {'ADD-S (mm)':>10s} {'/ diameter':>10s} {'x-y (mm)':>8s} {'yaw (deg)':>9s}  correct")
    n_ok = 0
    for g in gts:
        name = label[g.obj_id]
        o = by_model.get(names[g.obj_id])
        vis = f"{g.visib_fract:.2f}" if g.visib_fract is not None else "?"
        if o is None:
            print(f"{name:8s} {vis:>7s} {'not found':>10s}")
            continue
        mi = info[g.obj_id]
        e = M.adds(model_points(ds.load_model(g.obj_id)), o.pose, g.pose)
        dxy, dyaw = M.table_errors(o.pose, g.pose, res.camera_from_table, mi.symmetry)
        ok = e < 0.1 * mi.diameter
        n_ok += ok
        print(
            f"{name:8s} {vis:>7s} {e * 1000:10.1f} {e / mi.diameter:10.3f} {dxy * 1000:8.1f} {math.degrees(dyaw):9.1f}  {'yes' if ok else 'no'}"
        )
    print(f"{n_ok} of {len(gts)} objects within ADD-S < 0.1 diameter")
    path = out / "observed_vs_reconstructed.png"
    side_by_side_png(res.observed, res.depth, path)
    print(f"wrote {path} (left: observed object points, right: the estimated scene)  [{time.perf_counter() - t0:.1f} s]")
    return 0


if __name__ == "__main__":
    from perch_jax.cli import main as cli_main

    sys.exit(cli_main(["demo", *sys.argv[1:]]))
