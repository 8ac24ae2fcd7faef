"""``perch-jax render``: render a mesh at a pose to a depth .npy (debug your models)."""

from __future__ import annotations

import pathlib

import numpy as np

from perch_jax.cli.output import parse_floats
from perch_jax.errors import InputError


def add_parser(sub) -> None:
    r = sub.add_parser("render", help="render a mesh at a pose to a depth .npy (debug your models)")
    r.add_argument("--model", required=True, help="mesh file (obj, ply, stl, glb, gltf, off)")
    r.add_argument("--units", default="auto", choices=["m", "mm", "auto"], help="units of the mesh file (default: inferred)")
    r.add_argument("--pose", required=True, help="16 numbers: row-major 4x4 camera-from-model transform, metres")
    r.add_argument("--intrinsics", required=True, help="fx,fy,cx,cy in pixels")
    r.add_argument("--size", required=True, help="W,H in pixels")
    r.add_argument("--out", required=True, help="output .npy: float32 depth in metres, 0 where nothing is hit")
    r.set_defaults(fn=run)


def run(args) -> int:
    from perch_jax.geometry.camera import Camera
    from perch_jax.geometry.models import check_mesh, read_mesh
    from perch_jax.geometry.render import build_meshlets, render_full

    pose = np.array(parse_floats(args.pose, 16, "pose")).reshape(4, 4)
    R = pose[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0 or np.abs(pose[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InputError("pose", "must be a rigid transform: rotation (orthonormal, det +1) and last row 0,0,0,1")
    fx, fy, cx, cy = parse_floats(args.intrinsics, 4, "intrinsics")
    size = parse_floats(args.size, 2, "size")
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
