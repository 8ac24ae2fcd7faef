"""The ``perch-jax`` command line.

Every command exits 0 on success, 2 with a one-line ``error: <field>: <message>`` on bad input,
and 1 on an unexpected failure.
"""

from __future__ import annotations

import argparse
import json
import logging
import pathlib
import sys

import numpy as np

from perch_jax.errors import InputError, PerchError


def _floats(text: str, n: int, field: str) -> list[float]:
    try:
        vals = [float(x) for x in text.replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise InputError(field, f"expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise InputError(field, f"expected {n} comma-separated numbers, got {len(vals)}")
    if not all(np.isfinite(vals)):
        raise InputError(field, "numbers must be finite")
    return vals


def cmd_render(args) -> int:
    from perch_jax.camera import Camera
    from perch_jax.models import check_mesh, read_mesh
    from perch_jax.render import build_meshlets, render_full

    pose = np.array(_floats(args.pose, 16, "pose")).reshape(4, 4)
    R = pose[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0 or np.abs(pose[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InputError("pose", "must be a rigid transform: rotation (orthonormal, det +1) and last row 0,0,0,1")
    fx, fy, cx, cy = _floats(args.intrinsics, 4, "intrinsics")
    size = _floats(args.size, 2, "size")
    if any(s != int(s) for s in size):
        raise InputError("size", "width and height must be whole numbers of pixels")
    cam = Camera(fx, fy, cx, cy, int(size[0]), int(size[1]))
    mesh, units = check_mesh(read_mesh(args.model), args.units)
    # Rendered as given: no decimation, no culling (exact for any mesh).
    ml = build_meshlets(mesh.vertices, mesh.faces, closed=False)
    depth = render_full(ml, pose[None], cam)[0].astype(np.float32)
    out = pathlib.Path(args.out)
    if out.parent and not out.parent.exists():
        raise InputError("out", f"directory {out.parent} does not exist")
    np.save(out, depth)
    hit = depth > 0
    rng = f"{depth[hit].min():.4f}-{depth[hit].max():.4f} m" if hit.any() else "nothing hit"
    print(
        f"{out}: {cam.width}x{cam.height} float32 depth, {int(hit.sum())} pixels hit, depth {rng} ({len(mesh.faces)} faces, units {units})"
    )
    return 0


def cmd_bench(args) -> int:
    from perch_jax import bench

    return bench.main(args)


def cmd_demo(args) -> int:
    from perch_jax import demo

    return demo.main(args)


def cmd_synth(args) -> int:
    from perch_jax import synth

    return synth.main(args)


def cmd_eval(args) -> int:
    from perch_jax import evaluate

    return evaluate.main(args)


def cmd_estimate(args) -> int:
    from perch_jax import estimate_cli

    return estimate_cli.main(args)


def cmd_model(args) -> int:
    from perch_jax.models import load_model

    m = load_model(args.model, units=args.units, symmetry=args.symmetry, render_faces=None if args.render_faces == 0 else args.render_faces)
    s = m.summary()
    s["diameter_m"] = round(m.diameter, 5)
    s["resting_up_axes"] = [np.round(T[:3, :3].T @ [0, 0, 1.0], 3).tolist() for T in m.resting.transforms]
    print(json.dumps(s, indent=None if args.json else 2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="perch-jax", description="Multi-object pose estimation by deliberative perception (PERCH).")
    p.add_argument("-v", "--verbose", action="store_true", help="log progress and warnings")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render a mesh at a pose to a depth .npy (debug your models)")
    r.add_argument("--model", required=True, help="mesh file (obj, ply, stl, glb, gltf, off)")
    r.add_argument("--units", default="auto", choices=["m", "mm", "auto"], help="units of the mesh file (default: inferred)")
    r.add_argument("--pose", required=True, help="16 numbers: row-major 4x4 camera-from-model transform, metres")
    r.add_argument("--intrinsics", required=True, help="fx,fy,cx,cy in pixels")
    r.add_argument("--size", required=True, help="W,H in pixels")
    r.add_argument("--out", required=True, help="output .npy: float32 depth in metres, 0 where nothing is hit")
    r.set_defaults(fn=cmd_render)

    b = sub.add_parser("bench", help="hypotheses scored per second, side by side with the Open3D+NumPy baseline")
    b.add_argument("--quick", action="store_true", help="a short run (about 3 minutes on 2 cores)")
    b.add_argument("--json", action="store_true", help="print one JSON line (progress goes to stderr)")
    b.add_argument("--resolutions", help="comma-separated WxH scoring resolutions (default 160x120,320x240)")
    b.add_argument("--batches", help="comma-separated batch sizes (default: 64,256,1024,4096 at 160x120 and 64,1024 at 320x240)")
    b.add_argument("--models", type=int, help="use this many models (default 12; quick: 4)")
    b.add_argument("--no-baseline", action="store_true", help="skip the baseline")
    b.set_defaults(fn=cmd_bench)

    d = sub.add_parser("demo", help="estimate a generated occluded scene end to end (no external data)")
    d.add_argument("--out", default="demo-out", help="output directory (default demo-out)")
    d.add_argument("--seed", type=int, default=0, help="scene generator seed")
    d.add_argument("--time-limit", type=float, default=60.0, help="time limit (s) for the estimate, compilation included")
    d.set_defaults(fn=cmd_demo)

    s = sub.add_parser("synth", help="write a synthetic tabletop benchmark in BOP format")
    s.add_argument("--out", required=True, help="output dataset folder")
    s.add_argument("--scenes", type=int, default=30)
    s.add_argument("--objects", default="3-5", help="modelled objects per scene, N or MIN-MAX (default 3-5)")
    s.add_argument("--clutter", default="0-3", help="unmodelled clutter objects per scene, N or MIN-MAX (default 0-3)")
    s.add_argument("--noise", default="kinect", help="sensor noise: kinect, realsense or none")
    s.add_argument("--models", default="auto", help="ycbv, demo, auto (ycbv when present) or a folder of meshes")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(fn=cmd_synth)

    e = sub.add_parser("eval", help="score a BOP results CSV against a dataset's ground truth")
    e.add_argument("--bop", required=True, help="BOP dataset folder")
    e.add_argument("--results", required=True, help="results CSV (scene_id,im_id,obj_id,score,R,t,time)")
    e.add_argument("--json", action="store_true", help="print one JSON line")
    e.add_argument("--plots", help="write PNG plots (recall curves, observed vs estimated depth) here")
    e.add_argument("--no-vsd", action="store_true", help="skip VSD (it renders every matched pose)")
    e.set_defaults(fn=cmd_eval)

    x = sub.add_parser("estimate", help="estimate object poses in one image of a BOP dataset")
    x.add_argument("--bop", required=True, help="BOP dataset folder")
    x.add_argument("--scene-id", type=int, required=True)
    x.add_argument("--im-id", type=int, required=True)
    x.add_argument("--obj-ids", help="comma-separated object ids (repeat an id for replicates); default: the ground truth's")
    x.add_argument("--mask", help="PNG: non-zero pixels form the workspace")
    x.add_argument("--clutter", type=float, help="C-PERCH clutter penalty alpha (implies --method cperch for perch)")
    x.add_argument("--w", type=float, default=2.0, help="suboptimality bound of the search (default 2)")
    x.add_argument("--time-limit", type=float, default=30.0, help="seconds (default 30)")
    x.add_argument("--method", default="cperch", choices=["perch", "cperch", "d2p", "greedy", "bficp"])
    x.add_argument("--detections", help="JSON list of {label, box: [x0, y0, x1, y1], confidence} for d2p")
    x.add_argument("--grid-step", type=float, default=0.04, help="x-y discretisation in metres (default 0.04)")
    x.add_argument("--yaw-step", type=float, default=22.5, help="yaw discretisation in degrees (default 22.5)")
    x.add_argument("--out", required=True, help="results CSV (BOP format)")
    x.set_defaults(fn=cmd_estimate)

    m = sub.add_parser("model", help="load and preprocess a model; print its summary")
    m.add_argument("model", help="mesh file")
    m.add_argument("--units", default="auto", choices=["m", "mm", "auto"])
    m.add_argument("--symmetry", default=None, help="none | continuous[:x,y,z] | discrete:n[:x,y,z]")
    m.add_argument("--render-faces", type=int, default=1000, help="render-mesh face target (0: keep the mesh)")
    m.add_argument("--json", action="store_true")
    m.set_defaults(fn=cmd_model)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.fn(args) or 0)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except PerchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
