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
import time

from perch_jax.cli.output import say, side_by_side_png


def add_parser(sub) -> None:
    d = sub.add_parser("demo", help="estimate a generated occluded scene end to end (no external data)")
    d.add_argument("--out", default="demo-out", help="output directory (default demo-out)")
    d.add_argument("--seed", type=int, default=0, help="scene generator seed")
    d.add_argument("--time-limit", type=float, default=60.0, help="time limit (s) for the estimate, compilation included")
    d.set_defaults(fn=run)


def run(args) -> int:
    from perch_jax.data import metrics as M
    from perch_jax.data.bop import BopDataset
    from perch_jax.data.evaluate import model_points
    from perch_jax.data.synth import SynthConfig, generate
    from perch_jax.estimation.config import EstimatorConfig
    from perch_jax.estimation.dataset import estimate_image

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = out / "scene"
    generate(data, SynthConfig(scenes=1, objects=(4, 4), clutter=(1, 1), models="demo", seed=args.seed, wall_probability=0.0))
    ds = BopDataset(data)
    gts = ds.ground_truth(1, 0)
    info = ds.models_info()
    print(f"scene: {len(gts)} demo objects and 1 unmodelled clutter object, Kinect-like noise  [{time.perf_counter() - t0:.1f} s]")
    ids = [g.obj_id for g in gts]
    cfg = EstimatorConfig(method="cperch", time_limit=args.time_limit)
    res, ests, dt = estimate_image(ds, 1, 0, ids, cfg, progress=say)
    print(
        f"C-PERCH: {res.status}, cost {res.cost:.3f} (proven within {res.bound:g}x of the cheapest scene of the searched tree), {dt:.1f} s"
    )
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
