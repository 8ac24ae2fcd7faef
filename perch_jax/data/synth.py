"""``perch-jax synth``: hard synthetic tabletop scenes in BOP format, with ground truth.

Each scene: 3-5 modelled objects (the YCB-V meshes in ../shared, or the generated demo objects) at
random resting poses and yaws, placed touching each other (each new object slides towards one
already placed until it meets it, then backs off by 0-8 mm) so that they occlude one another from
most viewpoints; 0-3 unmodelled clutter objects placed the same way; a table top, the floor below
it and often a wall beside the table; a random camera (distance, elevation, azimuth, a little roll)
looking at the group, with the chosen sensor's intrinsics at the chosen image size
(:data:`INTRINSICS`: 640x480 or 1280x720); and depth sensor noise (noise.py: axial noise growing
with z^2, quantisation, dropouts at depth edges; for the RealSense also flying pixels and stereo
shadows). Objects are rendered from their full-resolution meshes.

``scene="stacked"`` (``perch-jax synth --scene stacked``) makes 6-DoF scenes: after the table
placement, about half of each scene's modelled objects (at least one) are re-posed in a uniformly
random orientation above another object and dropped straight down onto whatever is below
(:func:`drop`): they come to rest lying on, or leaning against, other objects or the table,
touching them, in poses no resting-pose grid covers (contact is tested by ray casts from the
vertices, so it is a touch, not a physically stable pose).

Written per scene (BOP layout, one image ``im_id`` 0 per scene): ``depth/000000.png`` (scale 0.1
mm), ``scene_camera.json``, ``scene_gt.json``, ``scene_gt_info.json`` (visib_fract,
px_count_visib, px_count_all, bbox_visib), ``scene_table.json`` (camera-from-table); and for the
dataset ``models/`` (obj_XXXXXX.ply in mm, models_info.json with diameters and symmetries) and
``synth.json`` (the parameters).
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import time

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from perch_jax.data.bop import pose_to_bop, symmetry_to_bop
from perch_jax.errors import InputError
from perch_jax.geometry.camera import Camera
from perch_jax.geometry.render import Meshlets, build_meshlets, render_full
from perch_jax.geometry.symmetry import Symmetry
from perch_jax.scene.depthio import write_depth_png
from perch_jax.scene.noise import SENSORS, apply_noise
from perch_jax.scene.table import look_at_table, yaw_matrix

YCBV_K = (1066.778, 1067.487, 312.9869, 241.3109)

# Pinhole intrinsics (fx, fy, cx, cy) per sensor and image size. "kinect": the YCB-Video camera (an
# Asus Xtion, structured light as the Kinect v1; the datasets of earlier versions); "realsense": a
# D435's depth aligned to its colour stream (about 69 x 42 degrees at 1280x720, a 4:3 crop at
# 640x480). Other sizes scale the entry of the same aspect ratio (else 640x480) to the width.
INTRINSICS = {
    "kinect": {(640, 480): YCBV_K},
    "realsense": {(640, 480): (615.0, 615.0, 320.0, 240.0), (1280, 720): (922.5, 922.5, 640.0, 360.0)},
}


def sensor_camera(sensor: str, width: int, height: int) -> Camera:
    """The :data:`INTRINSICS` camera of ``sensor`` ("none": kinect's) at ``width`` x ``height``."""
    table = INTRINSICS.get(sensor, INTRINSICS["kinect"])
    same = [wh for wh in table if wh[0] * height == wh[1] * width]
    w0, h0 = same[0] if same else (640, 480) if (640, 480) in table else next(iter(table))
    fx, fy, cx, cy = table[(w0, h0)]
    sx, sy = width / w0, height / h0
    return Camera(fx * sx, fy * sy, cx * sx, cy * sy, width, height)


# Geometric symmetries of the YCB-V objects, as a depth sensor sees them (texture ignored).
YCBV_SYMMETRY = {
    "002_master_chef_can": "continuous:0,0,1",
    "003_cracker_box": "discrete:2:1,0,0",
    "004_sugar_box": "discrete:2:1,0,0",
    "005_tomato_soup_can": "continuous:0,0,1",
    "007_tuna_fish_can": "continuous:0,0,1",
    "008_pudding_box": "discrete:2:0,0,1",
    "009_gelatin_box": "discrete:2:0,0,1",
    "010_potted_meat_can": "discrete:2:0,0,1",
    "024_bowl": "continuous:0,0,1",
    "036_wood_block": "discrete:4:0,0,1",
    "040_large_marker": "continuous:0,1,0",
    "061_foam_brick": "discrete:2:0,1,0",
}


@dataclasses.dataclass
class SynthConfig:
    scenes: int = 30
    objects: tuple[int, int] = (3, 5)
    clutter: tuple[int, int] = (0, 3)
    distance: tuple[float, float] = (0.6, 1.0)
    elevation_deg: tuple[float, float] = (15.0, 40.0)
    roll_deg: float = 8.0
    sensor: str = "kinect"
    wall_probability: float = 0.5
    width: int = 640
    height: int = 480
    seed: int = 0
    models: str = "auto"  # "ycbv", "demo", "auto" (ycbv when present), or a folder of meshes in mm
    gap_mm: tuple[float, float] = (0.0, 8.0)
    # Real objects sit off the plane fitted to the table (YCB-Video: lowest points 6-17 mm below
    # it, up axes ~10 degrees off; BENCHMARKS.md, real frames): each modelled object is lifted by
    # U(-lift, lift) mm and tilted by U(0, tilt) degrees about a random horizontal axis through
    # its origin. 0, 0 (the default) keeps the datasets of earlier versions.
    rest_lift_mm: float = 0.0
    rest_tilt_deg: float = 0.0
    # Systematic depth error (noise.depth_bias): surfaces appear up to this far behind (mm at 1 m).
    depth_bias_mm: float = 0.0
    scene: str = "table"  # or "stacked": some objects dropped onto others in free 6-DoF poses


@dataclasses.dataclass
class _Item:
    name: str
    obj_id: int | None  # None: unmodelled clutter
    mesh: trimesh.Trimesh
    meshlets: Meshlets
    rests: np.ndarray  # (n, 4, 4) table-from-model resting transforms
    rest_p: np.ndarray


def _item(name, obj_id, mesh, rests, rest_p) -> _Item:
    return _Item(name, obj_id, mesh, build_meshlets(mesh.vertices, mesh.faces, closed=False), np.asarray(rests), np.asarray(rest_p))


def model_items(which: str):
    """[(item, symmetry)] for the modelled objects, and a description of their source."""
    from perch_jax.geometry.models import cache_dir, find_ycbv, load_model
    from perch_jax.geometry.shapes import DEMO_OBJECTS, demo_symmetry, write_demo_objects

    out = []
    if which in ("auto", "ycbv") and find_ycbv() is not None:
        d = find_ycbv()
        info = json.loads((d.parent / "models_info.json").read_text())
        for name, v in sorted(info.items(), key=lambda kv: kv[1]["bop_obj_id"]):
            sym = Symmetry.parse(YCBV_SYMMETRY.get(name, "none"))
            m = load_model(d / f"{name}.ply", units="m", symmetry=sym)
            out.append((_item(name, int(v["bop_obj_id"]), m.mesh, m.resting.transforms, m.resting.probabilities), sym, m))
        return out, f"ycbv ({d})"
    if which == "ycbv":
        raise InputError("models", "the YCB-V meshes are not available (../shared/ycbv/models)")
    if which in ("auto", "demo"):
        paths = write_demo_objects(cache_dir() / "demo-objects")
        for i, n in enumerate(DEMO_OBJECTS, start=1):
            m = load_model(paths[n], units="m", symmetry=demo_symmetry(n))
            out.append((_item(n, i, m.mesh, m.resting.transforms, m.resting.probabilities), demo_symmetry(n), m))
        return out, "generated demo objects"
    d = pathlib.Path(which)
    if not d.is_dir():
        raise InputError("models", f"expected 'ycbv', 'demo', 'auto' or a folder of meshes, got {which!r}")
    files = sorted(p for p in d.iterdir() if p.suffix.lower() in (".ply", ".obj", ".stl", ".glb", ".off"))
    if not files:
        raise InputError("models", f"no meshes in {d}")
    for i, p in enumerate(files, start=1):
        m = load_model(p, units="auto")
        out.append((_item(p.stem, i, m.mesh, m.resting.transforms, m.resting.probabilities), m.symmetry, m))
    return out, str(d)


def clutter_item(rng) -> _Item:
    """A random unmodelled object: a box, a cylinder, a capsule or a lumpy ellipsoid."""
    kind = rng.choice(["box", "cylinder", "capsule", "blob"])
    if kind == "box":
        e = rng.uniform(0.03, 0.14, 3)
        m = trimesh.creation.box(extents=e)
    elif kind == "cylinder":
        m = trimesh.creation.cylinder(radius=rng.uniform(0.02, 0.05), height=rng.uniform(0.04, 0.16), sections=24)
    elif kind == "capsule":
        m = trimesh.creation.capsule(height=rng.uniform(0.03, 0.1), radius=rng.uniform(0.015, 0.035), count=(12, 12))
    else:
        m = trimesh.creation.icosphere(2, 1.0)
        m.apply_scale(rng.uniform(0.025, 0.06, 3))
        m.vertices += rng.normal(0, 0.003, m.vertices.shape)
    # Rest it on one of its faces: a random orientation, settled onto z = 0 is enough for clutter.
    R = trimesh.transformations.random_rotation_matrix(rng.random(3)) if kind == "blob" else np.eye(4)
    if kind in ("cylinder", "capsule") and rng.random() < 0.5:
        R = trimesh.transformations.rotation_matrix(math.pi / 2, [1, 0, 0])
    T = R.copy()
    T[2, 3] = -float((m.vertices @ R[:3, :3].T)[:, 2].min())
    return _item(f"clutter_{kind}", None, m, T[None], np.ones(1))


def _sat_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two convex polygons (k, 2) overlap (separating axis test)."""
    for poly in (a, b):
        e = np.roll(poly, -1, 0) - poly
        n = np.stack([-e[:, 1], e[:, 0]], 1)
        pa, pb = a @ n.T, b @ n.T
        if np.any((pa.max(0) < pb.min(0)) | (pb.max(0) < pa.min(0))):
            return False
    return True


def _footprint(item: _Item, T: np.ndarray) -> np.ndarray:
    v = item.mesh.vertices @ T[:3, :3].T + T[:3, 3]
    xy = v[:, :2]
    return xy[ConvexHull(xy).vertices]


def place(items: list[_Item], rng, gap_mm=(0.0, 8.0), region=0.35, view=None, along=0.6, front=()) -> list[np.ndarray] | None:
    """Table-from-model poses for items, each touching one already placed (see module docstring).

    Args:
      view: optional unit 2-vector, the camera's viewing direction projected on the table. With
        probability ``along`` a new object slides in along it (so it ends up in front of or behind
        one already placed, occluding or occluded); items whose index is in ``front`` come in from
        the camera's side.
    """
    placed, polys = [], []
    for idx, it in enumerate(items):
        for _attempt in range(300):
            k = rng.choice(len(it.rests), p=it.rest_p / it.rest_p.sum())
            T = yaw_matrix(rng.uniform(0, 2 * math.pi)) @ it.rests[k]
            base = _footprint(it, T)
            c0 = base.mean(0)
            if not polys:
                pos = rng.uniform(-0.03, 0.03, 2)
            else:
                j = rng.integers(len(polys))
                anchor = polys[j].mean(0)
                ang = rng.uniform(0, 2 * math.pi)
                u = np.array([math.cos(ang), math.sin(ang)])
                if view is not None and (idx in front or rng.random() < along):
                    side = -1.0 if idx in front else rng.choice([-1.0, 1.0])
                    v = side * np.asarray(view) + rng.normal(0, 0.35, 2)
                    u = v / np.linalg.norm(v)
                dist = 0.35
                pos = anchor + u * dist
                # Slide towards the anchor until something is hit, then back off by the gap.
                step = 0.004
                while dist > 0:
                    cand = anchor + u * (dist - step) - c0
                    poly = base + cand
                    if any(_sat_overlap(poly, q) for q in polys):
                        break
                    dist -= step
                pos = anchor + u * (dist + rng.uniform(*gap_mm) / 1000.0)
            poly = base - c0 + pos
            if np.abs(poly).max() > region or any(_sat_overlap(poly, q) for q in polys):
                continue
            T = T.copy()
            T[:2, 3] += pos - c0
            placed.append(T)
            polys.append(poly)
            break
        else:
            return None  # no room: the caller draws a new arrangement
    return placed


ROOM_EDGE = 0.08  # room surfaces are split into triangles no longer than this (m)


def _off_rest(T: np.ndarray, rng, lift: float, tilt_deg: float) -> np.ndarray:
    """A table-from-model pose lifted by U(-lift, lift) and tilted by U(0, tilt) about a random
    horizontal axis through the model origin."""
    from scipy.spatial.transform import Rotation

    a = rng.uniform(0, 2 * math.pi)
    R = Rotation.from_rotvec(math.radians(rng.uniform(0, tilt_deg)) * np.array([math.cos(a), math.sin(a), 0.0])).as_matrix()
    out = T.copy()
    out[:3, :3] = R @ T[:3, :3]
    out[2, 3] += rng.uniform(-lift, lift)
    return out


def drop(mesh: trimesh.Trimesh, T: np.ndarray, below: list[tuple[trimesh.Trimesh, np.ndarray]], floor: float = 0.0) -> np.ndarray:
    """``T`` (table-from-model) moved straight down until ``mesh`` touches the plane z = ``floor``
    or one of the meshes ``below`` ((mesh, table-from-model) pairs): the smallest vertical gap
    found by rays from its vertices downwards onto them and from their vertices upwards onto it."""

    def world(m, P):
        w = m.copy()
        w.apply_transform(P)
        return w

    a = world(mesh, T)
    gap = float(a.vertices[:, 2].min() - floor)
    for m, P in below:
        b = world(m, P)
        for src, dst, d in ((a, b, -1.0), (b, a, 1.0)):
            v = src.vertices
            loc, ray, _ = dst.ray.intersects_location(v, np.tile([0.0, 0.0, d], (len(v), 1)), multiple_hits=False)
            if len(loc):
                gap = min(gap, float(np.abs(v[ray, 2] - loc[:, 2]).min()))
    out = T.copy()
    out[2, 3] -= gap
    return out


def _stack(items, poses, chosen_n: int, rng) -> list[np.ndarray]:
    """Re-pose about half of the first ``chosen_n`` (modelled) items, at least one, in a random
    orientation above another item, and drop each onto what is below (see drop)."""
    from scipy.spatial.transform import Rotation

    poses = list(poses)
    k = max(1, chosen_n // 2) if chosen_n > 1 else 0
    movers = [int(i) for i in rng.permutation(chosen_n)[:k]]
    for i in movers:
        others = [j for j in range(len(items)) if j != i]
        base = int(rng.choice([j for j in others if j not in movers] or others))
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
        r = 0.5 * float(np.ptp(items[base].mesh.vertices[:, :2], 0).max())
        T[:2, 3] = poses[base][:2, 3] + rng.uniform(-r, r, 2)
        T[2, 3] = 1.0  # above everything: the drop brings it down
        poses[i] = drop(items[i].mesh, T, [(items[j].mesh, poses[j]) for j in others])
    return poses


def _box_item(name, extents, centre) -> tuple[trimesh.Trimesh, np.ndarray]:
    """A room box (table top, floor) finely triangulated: the renderer skips triangles with a vertex
    behind the camera, which for a two-triangle table top seen from above it would be."""
    m = _fine(trimesh.creation.box(extents=extents))
    T = np.eye(4)
    T[:3, 3] = centre
    return m, T


def _fine(m: trimesh.Trimesh) -> trimesh.Trimesh:
    v, f = trimesh.remesh.subdivide_to_size(m.vertices, m.faces, max_edge=ROOM_EDGE, max_iter=12)
    return trimesh.Trimesh(v, f, process=False)


def render_scene(cam: Camera, T_ct: np.ndarray, parts):
    """Depth and per-part visibility of [(meshlets, table-from-model)]: (depth, label, alone counts)."""
    depth = np.full((cam.height, cam.width), np.inf)
    label = np.full((cam.height, cam.width), -1)
    alone = []
    for i, (ml, T) in enumerate(parts):
        d = render_full(ml, (T_ct @ T)[None], cam)[0]
        hit = d > 0
        alone.append(int(hit.sum()))
        nearer = hit & (d < depth)
        depth[nearer] = d[nearer]
        label[nearer] = i
    depth[~np.isfinite(depth)] = 0
    return depth, label, alone


def generate(out, config: SynthConfig, progress=None) -> dict:
    """Write a synthetic BOP dataset to ``out``; returns the manifest."""
    say = progress or (lambda s: None)
    if config.sensor not in SENSORS:
        raise InputError("noise", f"unknown sensor {config.sensor!r}; use one of {', '.join(SENSORS)}")
    if config.scenes < 1:
        raise InputError("scenes", "must be at least 1")
    if not (0.3 <= config.distance[0] <= config.distance[1] <= 3.0):
        raise InputError("distance", f"expected 0.3 <= MIN <= MAX <= 3 (m), got {config.distance}")
    if not 0 <= config.depth_bias_mm <= 50:
        raise InputError("depth_bias", f"must be between 0 and 50 mm, got {config.depth_bias_mm}")
    if config.scene not in ("table", "stacked"):
        raise InputError("scene", f"must be table or stacked, got {config.scene!r}")
    if not (64 <= config.width <= 4096 and 48 <= config.height <= 4096):
        raise InputError("resolution", f"expected 64-4096 x 48-4096 pixels, got {config.width}x{config.height}")
    lo, hi = config.objects
    if not 1 <= lo <= hi:
        raise InputError("objects", f"expected 1 <= min <= max, got {config.objects}")
    out = pathlib.Path(out)
    rng = np.random.default_rng(config.seed)
    t0 = time.perf_counter()
    entries, source = model_items(config.models)
    if hi > len(entries):
        raise InputError("objects", f"{hi} objects per scene but only {len(entries)} models")
    say(f"models: {len(entries)} from {source}")
    mdir = out / "models"
    mdir.mkdir(parents=True, exist_ok=True)
    info = {}
    for it, sym, m in entries:
        p = mdir / f"obj_{it.obj_id:06d}.ply"
        if not p.exists():
            mm = it.mesh.copy()
            mm.apply_scale(1000.0)
            mm.export(p)
        lo3, hi3 = it.mesh.bounds * 1000
        info[str(it.obj_id)] = {
            "diameter": m.diameter * 1000,
            "min_x": lo3[0], "min_y": lo3[1], "min_z": lo3[2],
            "size_x": hi3[0] - lo3[0], "size_y": hi3[1] - lo3[1], "size_z": hi3[2] - lo3[2],
            "name": it.name,
            **symmetry_to_bop(sym),
        }  # fmt: skip
    (mdir / "models_info.json").write_text(json.dumps(info, indent=1))
    cam = sensor_camera(config.sensor, config.width, config.height)
    scenes = []
    for s in range(1, config.scenes + 1):
        n_obj = int(rng.integers(lo, hi + 1))
        chosen = [entries[i] for i in rng.choice(len(entries), n_obj, replace=False)]
        clutter = [clutter_item(rng) for _ in range(int(rng.integers(config.clutter[0], config.clutter[1] + 1)))]
        items = [c[0] for c in chosen] + clutter
        # The camera's azimuth is drawn first, so that objects can be lined up along its view.
        azimuth = rng.uniform(0, 360)
        a = math.radians(azimuth)
        view = np.array([-math.sin(a), math.cos(a)])  # look_at_table: the camera sits at -view
        order = list(rng.permutation(len(chosen))) + list(range(len(chosen), len(items)))
        front = {k for k in range(len(chosen), len(items)) if rng.random() < 0.6}  # clutter in front
        for _ in range(50):
            poses_o = place([items[i] for i in order], rng, config.gap_mm, view=view, front=front)
            if poses_o is not None:
                break
        else:
            raise RuntimeError(f"scene {s}: could not place {len(items)} objects without collisions")
        poses = [None] * len(items)
        for i, T in zip(order, poses_o):
            poses[i] = T
        if config.rest_lift_mm > 0 or config.rest_tilt_deg > 0:
            for i in range(len(chosen)):
                poses[i] = _off_rest(poses[i], rng, config.rest_lift_mm / 1000.0, config.rest_tilt_deg)
        if config.scene == "stacked":
            poses = _stack(items, poses, len(chosen), rng)
        centre = np.mean([T[:2, 3] for T in poses[: len(chosen)]], 0)
        # A camera a robot would have: no object nearer than 35 cm (corners of the objects'
        # bounding boxes), looking at the group.
        for _ in range(50):
            T_ct = look_at_table(rng.uniform(*config.distance), rng.uniform(*config.elevation_deg), azimuth, (centre[0], centre[1], 0.04))
            roll = math.radians(rng.uniform(-config.roll_deg, config.roll_deg))
            Rr = np.eye(4)
            Rr[:2, :2] = [[math.cos(roll), -math.sin(roll)], [math.sin(roll), math.cos(roll)]]
            T_ct = Rr @ T_ct
            near = min(
                float(((it.mesh.bounding_box.vertices @ (T_ct @ T)[:3, :3].T) + (T_ct @ T)[:3, 3])[:, 2].min())
                for it, T in zip(items, poses)
            )
            if near >= 0.35:
                break
            azimuth = (azimuth + rng.uniform(-40, 40)) % 360
        # The room: table top (its surface at z = 0), floor 0.72 m below, and sometimes a wall.
        table_size = (rng.uniform(0.8, 1.4), rng.uniform(0.6, 1.0), 0.04)
        room = [_box_item("table", table_size, (centre[0] + rng.uniform(-0.1, 0.1), centre[1] + rng.uniform(-0.1, 0.1), -0.02))]
        room.append(_box_item("floor", (6.0, 6.0, 0.02), (centre[0], centre[1], -0.73)))
        if rng.random() < config.wall_probability:
            # Behind the objects as seen from the camera, beyond the table's edge.
            cam_xy = np.linalg.inv(T_ct)[:2, 3]
            away = centre - cam_xy
            if np.linalg.norm(away) < 1e-3:  # a camera straight above: any side
                away = np.array([math.cos(azimuth_rad := math.radians(azimuth)), math.sin(azimuth_rad)])
            away /= np.linalg.norm(away)
            c = centre + away * (max(table_size[:2]) / 2 + rng.uniform(0.05, 0.3))
            yaw = math.atan2(away[1], away[0])
            w = _fine(trimesh.creation.box(extents=(0.05, 2.5, 1.8)))
            Tw = yaw_matrix(yaw)
            Tw[:3, 3] = (c[0], c[1], 0.2)
            room.append((w, Tw))
        parts = [(it.meshlets, T) for it, T in zip(items, poses)] + [(build_meshlets(m.vertices, m.faces, False), T) for m, T in room]
        clean, label, alone = render_scene(cam, T_ct, parts)
        noisy = apply_noise(clean, config.sensor, rng, fx=cam.fx, bias_mm=config.depth_bias_mm)
        sdir = out / "test" / f"{s:06d}"
        (sdir / "depth").mkdir(parents=True, exist_ok=True)
        write_depth_png(sdir / "depth" / "000000.png", noisy, 0.1)
        gt, gt_info = [], []
        for i, (it, _sym, _m) in enumerate(chosen):
            T_cm = T_ct @ poses[i]
            R9, t3 = pose_to_bop(T_cm)
            gt.append({"obj_id": it.obj_id, "cam_R_m2c": R9, "cam_t_m2c": t3})
            vis = label == i
            n_vis = int(vis.sum())
            ys, xs = np.nonzero(vis)
            bbox = [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1), int(ys.max() - ys.min() + 1)] if n_vis else [-1, -1, -1, -1]
            gt_info.append({"visib_fract": n_vis / max(alone[i], 1), "px_count_visib": n_vis, "px_count_all": alone[i], "bbox_visib": bbox})
        (sdir / "scene_gt.json").write_text(json.dumps({"0": gt}))
        (sdir / "scene_gt_info.json").write_text(json.dumps({"0": gt_info}))
        (sdir / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": cam.K.reshape(-1).tolist(), "depth_scale": 0.1}}))
        (sdir / "scene_table.json").write_text(json.dumps({"0": {"cam_T_table": T_ct.reshape(-1).tolist()}}))
        vf = [g["visib_fract"] for g in gt_info]
        scenes.append({"scene_id": s, "objects": [c[0].name for c in chosen], "clutter": [c.name for c in clutter], "visib_fract": vf})
        say(f"scene {s}/{config.scenes}: {n_obj} objects, {len(clutter)} clutter, visible {', '.join(f'{v:.2f}' for v in vf)}")
    manifest = {"config": dataclasses.asdict(config), "models": source, "scenes": scenes, "seconds": round(time.perf_counter() - t0, 1)}
    (out / "synth.json").write_text(json.dumps(manifest, indent=1))
    return manifest
