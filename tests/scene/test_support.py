"""Support-plane estimation and preprocessing on rendered tabletop frames."""

from __future__ import annotations

import math
import os
import pathlib

import numpy as np
import pytest
import trimesh

from perch_jax.data.synth import render_scene, sensor_camera
from perch_jax.errors import InputError
from perch_jax.geometry.camera import Camera
from perch_jax.geometry.render import build_meshlets
from perch_jax.scene.noise import apply_noise
from perch_jax.scene.observation import make_observation
from perch_jax.scene.preprocess import preprocess
from perch_jax.scene.support import estimate_table
from perch_jax.scene.table import look_at_table
from tests.conftest import YCBV_K, plane_error

# -- depth files -------------------------------------------------------------------------------


# -- support plane ------------------------------------------------------------------------------


def tabletop_frame(rng, *, roll=0.0, wall=True, holes=True, elevation=50.0, distance=0.85, noise="kinect", cam=None):
    """A rendered table with objects on it, the floor below and a wall beside: (obs, T_ct, object mask)."""
    cam = cam or Camera(*YCBV_K, 640, 480)
    T_ct = look_at_table(distance, elevation, rng.uniform(0, 360), (0.0, 0.0, 0.0))
    r = math.radians(roll)
    Rr = np.eye(4)
    Rr[:2, :2] = [[math.cos(r), -math.sin(r)], [math.sin(r), math.cos(r)]]
    T_ct = Rr @ T_ct
    parts = []
    table = trimesh.creation.box(extents=(1.2, 0.8, 0.04))
    parts.append((table, np.eye(4) @ trimesh.transformations.translation_matrix([0, 0, -0.02])))
    parts.append((trimesh.creation.box(extents=(6, 6, 0.02)), trimesh.transformations.translation_matrix([0, 0, -0.75])))
    if wall:
        cam_xy = np.linalg.inv(T_ct)[:2, 3]
        away = -cam_xy / np.linalg.norm(cam_xy)
        W = trimesh.transformations.rotation_matrix(math.atan2(away[1], away[0]), [0, 0, 1])
        W[:3, 3] = [*(away * 0.5), 0.3]
        parts.append((trimesh.creation.box(extents=(0.05, 2.0, 1.8)), W))
    objs = [trimesh.creation.cylinder(0.035, 0.12), trimesh.creation.box((0.08, 0.14, 0.06)), trimesh.creation.icosphere(2, 0.04)]
    for k, (m, (x, y)) in enumerate(zip(objs, [(-0.08, 0.02), (0.05, -0.04), (0.1, 0.08)])):
        z = -m.bounds[0, 2]
        parts.insert(k, (m, trimesh.transformations.translation_matrix([x, y, z])))
    depth, label, _ = render_scene(cam, T_ct, [(build_meshlets(m.vertices, m.faces, False), T) for m, T in parts])
    depth = apply_noise(depth, noise, rng, fx=cam.fx)
    if holes:  # missing borders and a few blobs of missing depth
        depth[:, :25] = 0
        depth[-15:] = 0
        for _ in range(6):
            y, x = rng.integers(0, 480), rng.integers(0, 640)
            depth[max(0, y - 12) : y + 12, max(0, x - 12) : x + 12] = 0
    return make_observation(depth, cam), T_ct, (label >= 0) & (label < len(objs))


@pytest.mark.parametrize(
    "roll, wall, elevation",
    # side views to straight down, any roll, with and without a wall beside the table
    [
        (0, True, 50),
        (15, True, 35),
        (-20, False, 65),
        (8, True, 45),
        (90, True, 30),
        (180, True, 50),
        (-135, False, 75),
        (40, False, 90),
        (0, True, 15),
    ],
)
def test_plane_is_recovered_within_1_degree_and_3_mm(roll, wall, elevation):
    """With no hint of "up": the table is found whatever the camera's roll and elevation."""
    rng = np.random.default_rng(int(elevation + roll) % 1000)
    obs, T_ct, _ = tabletop_frame(rng, roll=roll, wall=wall, elevation=elevation)
    t = estimate_table(obs)
    ang, dist, _ = plane_error(t, T_ct)
    assert ang < 1.0 and dist < 0.003, (ang, dist)
    # the table frame is a right-handed rigid transform with +z up (towards the camera)
    R = t.camera_from_table[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
    assert t.height(np.zeros(3)) > 0


def test_wide_top_down_realsense_view_takes_the_table_not_the_far_floor():
    """Straight down through a wide 1280x720 RealSense lens the floor shows all round the table,
    1.7 m away, where the depth noise (and the flying pixels of the table's edge) reach more than
    1 cm above it: that is not something standing on the floor, and the table is found."""
    rng = np.random.default_rng(5)
    obs, T_ct, _ = tabletop_frame(rng, wall=False, elevation=88, distance=1.0, noise="realsense", cam=sensor_camera("realsense", 1280, 720))
    ang, dist, _ = plane_error(estimate_table(obs), T_ct)
    assert ang < 1.0 and dist < 0.003, (ang, dist)


def test_objects_on_a_board_rest_on_the_board_not_on_the_table_beside_it():
    """Objects on a board (25 mm thick) with the table showing beside it and a box of clutter on
    that table, as on LM-O (whose board is 13 mm): the support is the board's top, where the
    objects touch, not the lowest plane with something on it (which the table beside the board
    also is). (With a 13-mm board in this view RANSAC's first plane runs 2 degrees tilted
    through the board and the table both, so the board is never a candidate: not covered here.)"""
    rng = np.random.default_rng(3)
    cam = Camera(*YCBV_K, 640, 480)
    T_ct = look_at_table(0.9, 50, 30.0, (0.0, 0.0, 0.0))
    board_top = T_ct @ trimesh.transformations.translation_matrix([0, 0, 0.025])
    parts = [
        (trimesh.creation.box(extents=(1.6, 1.2, 0.04)), trimesh.transformations.translation_matrix([0, 0, -0.02])),
        (trimesh.creation.box(extents=(0.42, 0.36, 0.025)), trimesh.transformations.translation_matrix([0, 0, 0.0125])),
        (trimesh.creation.box(extents=(0.1, 0.1, 0.08)), trimesh.transformations.translation_matrix([-0.35, 0.1, 0.04])),
    ]
    objs = [trimesh.creation.cylinder(0.035, 0.12), trimesh.creation.box((0.08, 0.14, 0.06)), trimesh.creation.icosphere(2, 0.04)]
    for m, (x, y) in zip(objs, [(-0.08, 0.02), (0.05, -0.04), (0.1, 0.08)]):
        parts.append((m, trimesh.transformations.translation_matrix([x, y, 0.025 - m.bounds[0, 2]])))
    depth, _, _ = render_scene(cam, T_ct, [(build_meshlets(m.vertices, m.faces, False), T) for m, T in parts])
    obs = make_observation(apply_noise(depth, "kinect", rng, fx=cam.fx), cam)
    ang, dist, _ = plane_error(estimate_table(obs), board_top)
    assert ang < 1.0 and dist < 0.003, (ang, dist)


REAL = pathlib.Path(os.environ.get("PERCH_JAX_REAL", pathlib.Path(__file__).resolve().parents[3] / "shared" / "real"))


@pytest.mark.parametrize("dataset, scene, im", [("lmo", 2, 3), ("ycbv", 1, 0)])
def test_real_frames_support_is_what_the_annotated_objects_stand_on(dataset, scene, im):
    """On the shared real frames the table found is the surface under the annotated objects: the
    median |height| of their lowest points above it is at most 6 mm (measured 4.5 mm on LM-O, whose
    objects stand on a board 13 mm above the table beside it, and 0.7 mm on YCB-V scene 1, whose
    table splits into a core and a tilted rim; the lowest supported plane gave 11 and 9.6 mm).
    YCB-V scene 2 is left out: its annotated objects sink 6-13 mm into the plane found (the same
    plane with either rule), and further into the others."""
    if not (REAL / dataset).is_dir():
        pytest.skip(f"{REAL / dataset} absent")
    from perch_jax.data.bop import BopDataset

    ds = BopDataset(REAL / dataset)
    t = estimate_table(ds.observation(scene, im))
    lows = []
    for g in ds.ground_truth(scene, im):
        v = ds.load_model(g.obj_id).mesh.vertices @ g.pose[:3, :3].T + g.pose[:3, 3]
        lows.append(float(t.height(v).min()))
    assert np.median(np.abs(lows)) <= 0.006, np.round(np.array(lows) * 1000, 1)


def test_up_hint_keeps_the_search_near_it():
    """A given "up" restricts the planes considered: the wall of a frame is never its table, and a
    hint that points away from every plane in view is refused clearly."""
    rng = np.random.default_rng(7)
    obs, T_ct, _ = tabletop_frame(rng, roll=10, wall=True, elevation=40)
    true_up = T_ct[:3, 2]
    ang, dist, _ = plane_error(estimate_table(obs, up_hint=true_up, max_tilt_deg=20), T_ct)
    assert ang < 1.0 and dist < 0.003
    sideways = np.cross(true_up, [1.0, 0, 0])
    sideways = np.cross(sideways, true_up)  # horizontal, perpendicular to the normal
    with pytest.raises(InputError, match="no support plane"):
        estimate_table(obs, up_hint=sideways / np.linalg.norm(sideways), max_tilt_deg=10)


def test_preprocessing_keeps_the_objects_and_drops_table_wall_floor():
    rng = np.random.default_rng(3)
    obs, T_ct, objects = tabletop_frame(rng, roll=5, wall=True)
    pre = preprocess(obs)
    kept = pre.objects
    valid_obj = objects & obs.valid
    # nearly all visible object pixels survive, almost nothing else does
    assert (kept & valid_obj).sum() / valid_obj.sum() > 0.85
    assert (kept & ~objects).sum() < 0.02 * kept.sum()
    x0, x1, y0, y1 = pre.region
    # the search region (table frame of the estimate) holds the objects' true positions
    inv = np.linalg.inv(pre.table.camera_from_table) @ T_ct
    for x, y in [(-0.08, 0.02), (0.05, -0.04), (0.1, 0.08)]:
        p = inv @ [x, y, 0, 1]
        assert x0 <= p[0] <= x1 and y0 <= p[1] <= y1


def test_preprocessing_errors(camera):
    obs, _, _ = tabletop_frame(np.random.default_rng(0), wall=False, holes=False)
    with pytest.raises(InputError) as e:
        preprocess(obs, bounds=(1, 0, 0, 1))
    assert e.value.field == "bounds"
    with pytest.raises(InputError) as e:
        preprocess(obs, mask=np.ones((10, 10), bool))
    assert e.value.field == "mask"
    flat = make_observation(np.full((480, 640), 0.9), camera)  # a wall facing the camera: no table
    with pytest.raises(InputError, match="no support plane"):
        estimate_table(flat)


def test_concurrent_plane_fits_leave_the_warning_filters_as_they_were():
    """Plane fits in eight threads, half of them with no valid plane (skimage warns "no inliers",
    silenced inside the fit): afterwards the process's warning filters are exactly the ones
    before (an unguarded warnings.catch_warnings, exited out of order, left "ignore" behind)."""
    import threading
    import warnings

    from perch_jax.scene.support import fit_plane

    rng = np.random.default_rng(0)
    flat = np.c_[rng.uniform(-1, 1, (300, 2)), rng.normal(0, 1e-3, 300)]
    band = np.full(300, 0.004)
    before = list(warnings.filters)
    found = []

    def work(k):
        for i in range(40):
            up = np.array([0.0, 0.0, 1.0]) if (k + i) % 2 else np.array([1.0, 0.0, 0.0])  # no plane faces +x
            found.append(fit_plane(flat, band, np.random.default_rng(i), 20, lambda n, up=up: abs(n @ up) >= 0.95) is not None)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert list(warnings.filters) == before
    assert sum(found) == 160  # the +z fits found the plane, the +x ones none
