"""``perch-jax estimate``: estimate object poses in one image of a BOP dataset and write BOP results."""

from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np

from perch_jax.bop import BopDataset, Estimate, write_results
from perch_jax.errors import InputError


def parse_ids(text: str, field: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(field, f"expected comma-separated integers, got {text!r}") from None
    if not ids:
        raise InputError(field, "give at least one id")
    return ids


def run_image(ds: BopDataset, scene_id: int, im_id: int, obj_ids: list[int], cfg, mask=None, progress=None):
    from perch_jax.perch import estimate

    models = {}
    for oid in obj_ids:
        if oid not in models:
            models[oid] = ds.load_model(oid)
    objs = [models[o] for o in obj_ids]
    t0 = time.perf_counter()
    res = estimate(ds.observation(scene_id, im_id), objs, cfg, mask=mask, progress=progress)
    dt = time.perf_counter() - t0
    by_name = {m.name: oid for oid, m in models.items()}
    ests = [
        Estimate(scene_id, im_id, by_name[o.model], float(1.0 / (1.0 + max(o.cost, 0.0))) if np.isfinite(o.cost) else 0.0, o.pose, dt)
        for o in res.objects
    ]
    return res, ests, dt


def main(args) -> int:
    from perch_jax.perch import EstimatorConfig

    say = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    ds = BopDataset(args.bop)
    ds.scene_dir(args.scene_id)
    if args.im_id not in ds.image_ids(args.scene_id):
        raise InputError("im_id", f"image {args.im_id} is not in scene {args.scene_id}")
    obj_ids = parse_ids(args.obj_ids, "obj_ids") if args.obj_ids else [g.obj_id for g in ds.ground_truth(args.scene_id, args.im_id)]
    mask = None
    if args.mask:
        from PIL import Image

        p = pathlib.Path(args.mask)
        if not p.exists():
            raise InputError("mask", f"no such file: {p}")
        mask = np.asarray(Image.open(p)) > 0
        if mask.ndim == 3:
            mask = mask.any(-1)
    detections = None
    if args.detections:
        p = pathlib.Path(args.detections)
        if not p.exists():
            raise InputError("detections", f"no such file: {p}")
        try:
            detections = json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise InputError("detections", f"{p} is not valid JSON: {e}") from None
        if not isinstance(detections, list) or not all(isinstance(d, dict) and {"label", "box"} <= set(d) for d in detections):
            raise InputError("detections", "expected a JSON list of {label, box: [x0, y0, x1, y1], confidence}")
    cfg = EstimatorConfig(
        method=args.method, w=args.w, time_limit=args.time_limit, alpha=args.clutter if args.clutter is not None else 0.5,
        detections=detections, grid_step=args.grid_step, yaw_step_deg=args.yaw_step,
    )  # fmt: skip
    if args.clutter is not None and args.method == "perch":
        cfg.method = "cperch"
    res, ests, dt = run_image(ds, args.scene_id, args.im_id, obj_ids, cfg, mask=mask, progress=say)
    write_results(args.out, ests)
    for o in res.objects:
        say(f"{o.model}: x {o.x:+.3f} y {o.y:+.3f} m, yaw {np.degrees(o.yaw):+6.1f} deg, rest {o.rest}, cost {o.cost:.3f}")
    if res.stats.get("not_found"):
        say(f"not found: {', '.join(res.stats['not_found'])}")
    print(f"{args.out}: {len(ests)} estimates, status {res.status}, cost {res.cost:.4f}, bound {res.bound:.3g}, {dt:.1f} s")
    return 0
