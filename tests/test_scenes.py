"""Depth I/O, support-plane estimation and preprocessing, BOP reading/writing, the synthetic generator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from PIL import Image

from perch_jax import bop as B
from perch_jax.camera import Camera
from perch_jax.depthio import read_depth, write_depth_png
from perch_jax.errors import InputError, NotFoundError
from perch_jax.noise import apply_noise
from perch_jax.observation import make_observation
from perch_jax.plane import estimate_table, preprocess
from perch_jax.render import build_meshlets
from perch_jax.synth import SynthConfig, generate, place, render_scene
from perch_jax.table import look_at_table
from tests.conftest import YCBV_K

# -- depth files -------------------------------------------------------------------------------


def test_png_round_trip_with_depth_scale(tmp_path):
    d = np.zeros((48, 64), np.float32)
    d[10:20, 10:30] = 0.8123
    d[30:40, 5:9] = 1.5
    write_depth_png(tmp_path / "d.png", d, depth_scale=0.1)
    back = read_depth(tmp_path / "d.png", depth_scale=0.1)
    assert back.dtype == np.float32 and np.abs(back - d).max() <= 0.00005 + 1e-7
    raw = np.asarray(Image.open(tmp_path / "d.png"))
    assert raw.dtype == np.uint16 and raw[15, 15] == 8123  # BOP: value * scale = millimetres


def test_npy_depth_and_missing_values(tmp_path):
    d = np.full((8, 8), 0.7, np.float32)
    d[0] = np.nan
    d[1] = np.inf
    d[2] = 0
    np.save(tmp_path / "d.npy", d)
    back = read_depth(tmp_path / "d.npy")
    assert np.all(back[:3] == 0) and np.all(back[3:] == pytest.approx(0.7))


def test_depth_file_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_depth(tmp_path / "x.png", 0.1)
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "rgb8.png")
    with pytest.raises(InputError, match="16-bit"):
        read_depth(tmp_path / "rgb8.png", 1.0)
    write_depth_png(tmp_path / "ok.png", np.ones((4, 4)), 1.0)
    with pytest.raises(InputError) as e:
        read_depth(tmp_path / "ok.png", None)
    assert e.value.field == "depth_scale"
    for bad in (0, -1, 1e6, float("nan"), "x"):
        with pytest.raises(InputError) as e:
            read_depth(tmp_path / "ok.png", bad)
        assert e.value.field == "depth_scale"
    np.save(tmp_path / "i.npy", np.ones((4, 4), np.int32))
    with pytest.raises(InputError, match="float"):
        read_depth(tmp_path / "i.npy")
    with pytest.raises(InputError, match="does not fit"):
        write_depth_png(tmp_path / "far.png", np.full((2, 2), 9.0), 0.1)


# -- support plane ------------------------------------------------------------------------------


def tabletop_frame(rng, *, roll=0.0, wall=True, holes=True, elevation=50.0, distance=0.85, noise="kinect"):
    """A rendered table with objects on it, the floor below and a wall beside: (obs, T_ct, object mask)."""
    cam = Camera(*YCBV_K, 640, 480)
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
    depth = apply_noise(depth, noise, rng)
    if holes:  # missing borders and a few blobs of missing depth
        depth[:, :25] = 0
        depth[-15:] = 0
        for _ in range(6):
            y, x = rng.integers(0, 480), rng.integers(0, 640)
            depth[max(0, y - 12) : y + 12, max(0, x - 12) : x + 12] = 0
    return make_observation(depth, cam), T_ct, (label >= 0) & (label < len(objs))


def plane_error(table, T_ct):
    n_true = T_ct[:3, :3] @ np.array([0, 0, 1.0])
    d_true = -float(n_true @ T_ct[:3, 3])
    ang = math.degrees(math.acos(np.clip(table.normal @ n_true, -1, 1)))
    # offset error: distance along the normal at the true origin
    return ang, abs(table.normal @ T_ct[:3, 3] + table.offset), abs(table.offset - d_true)


@pytest.mark.parametrize("roll, wall, elevation", [(0, True, 50), (15, True, 35), (-20, False, 65), (8, True, 45)])
def test_plane_is_recovered_within_1_degree_and_3_mm(roll, wall, elevation):
    rng = np.random.default_rng(int(elevation + roll))
    obs, T_ct, _ = tabletop_frame(rng, roll=roll, wall=wall, elevation=elevation)
    t = estimate_table(obs)
    ang, dist, _ = plane_error(t, T_ct)
    assert ang < 1.0 and dist < 0.003, (ang, dist)
    # the table frame is a right-handed rigid transform with +z up (towards the camera)
    R = t.camera_from_table[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) > 0
    assert t.height(np.zeros(3)) > 0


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


# -- placement and the generator ----------------------------------------------------------------


def test_placement_touches_without_collisions(demo_models):
    from perch_jax.synth import _footprint, _item, _sat_overlap

    rng = np.random.default_rng(0)
    items = [_item(n, i, m.mesh, m.resting.transforms, m.resting.probabilities) for i, (n, m) in enumerate(demo_models.items())]
    poses = place(items, rng)
    assert poses is not None
    polys = [_footprint(it, T) for it, T in zip(items, poses)]
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            assert not _sat_overlap(polys[i], polys[j])
        # every object rests on the table
        v = items[i].mesh.vertices @ poses[i][:3, :3].T + poses[i][:3, 3]
        assert abs(v[:, 2].min()) < 1e-6

    # and each one but the first touches a neighbour (within the 8 mm gap plus the 4 mm slide step)
    def poly_distance(a, b):
        def point_seg(p, q0, q1):
            d = q1 - q0
            t = np.clip(((p[:, None, :] - q0) * d).sum(-1) / np.maximum((d * d).sum(-1), 1e-12), 0, 1)
            return np.linalg.norm(p[:, None, :] - (q0 + t[..., None] * d), axis=-1).min()

        return min(point_seg(a, b, np.roll(b, -1, 0)), point_seg(b, a, np.roll(a, -1, 0)))

    for i in range(1, len(polys)):
        gaps = [poly_distance(polys[i], polys[j]) for j in range(len(polys)) if j != i]
        assert min(gaps) < 0.0125, (i, min(gaps))


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    generate(out, SynthConfig(scenes=3, objects=(3, 4), clutter=(1, 2), models="demo", seed=1))
    return out


def test_synth_writes_a_readable_bop_dataset(synth_dir):
    ds = B.BopDataset(synth_dir)
    assert ds.scene_ids() == [1, 2, 3]
    man = json.loads((synth_dir / "synth.json").read_text())
    vf = np.concatenate([s["visib_fract"] for s in man["scenes"]])
    assert np.all((vf >= 0) & (vf <= 1)) and vf.min() < 0.9  # touching objects occlude each other
    for s in ds.scene_ids():
        cam, scale = ds.camera(s, 0)
        assert (cam.width, cam.height) == (640, 480) and scale == 0.1
        d = ds.depth(s, 0)
        assert d.shape == (480, 640) and 0.3 < np.median(d[d > 0]) < 3
        gts = ds.ground_truth(s, 0)
        T_ct = ds.table(s, 0)
        assert 3 <= len(gts) <= 4 and T_ct is not None
        for g in gts:
            m = ds.load_model(g.obj_id)
            v = m.mesh.vertices @ (np.linalg.inv(T_ct) @ g.pose)[:3, :3].T + (np.linalg.inv(T_ct) @ g.pose)[:3, 3]
            assert abs(v[:, 2].min()) < 1e-4  # resting on the table
            assert g.visib_fract is not None
    # the table is recoverable from the noisy frame
    obs = ds.observation(1, 0)
    ang, dist, _ = plane_error(estimate_table(obs), ds.table(1, 0))
    assert ang < 1 and dist < 0.003


def test_bop_reader_errors(synth_dir, tmp_path):
    ds = B.BopDataset(synth_dir)
    with pytest.raises(NotFoundError):
        ds.scene_dir(99)
    with pytest.raises(NotFoundError):
        ds.camera(1, 5)
    with pytest.raises(NotFoundError):
        ds.model_info(999)
    with pytest.raises(InputError, match="no such dataset"):
        B.BopDataset(tmp_path / "nope")
    broken = tmp_path / "broken"
    (broken / "test" / "000001").mkdir(parents=True)
    (broken / "test" / "000001" / "scene_camera.json").write_text('{"0": {"cam_K": [1,0,0,0,1,0,0,0,1], "depth_scale": -3}}')
    with pytest.raises(InputError) as e:
        B.BopDataset(broken).camera(1, 0)
    assert "depth" in e.value.field
    (broken / "test" / "000001" / "scene_gt.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        B.BopDataset(broken).ground_truth(1, 0)


def test_results_csv_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    from scipy.spatial.transform import Rotation

    ests = []
    for k in range(5):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=k).as_matrix()
        T[:3, 3] = rng.uniform(-0.3, 0.3, 3) + [0, 0, 0.8]
        ests.append(B.Estimate(1, 0, k + 1, 0.5 + k, T, 1.25))
    p = tmp_path / "r.csv"
    B.write_results(p, ests)
    assert p.read_text().splitlines()[0] == "scene_id,im_id,obj_id,score,R,t,time"
    back = B.read_results(p)
    for a, b in zip(ests, back):
        assert (a.scene_id, a.im_id, a.obj_id) == (b.scene_id, b.im_id, b.obj_id)
        assert np.allclose(a.pose, b.pose, atol=1e-6) and b.time == pytest.approx(1.25)
    # t is in millimetres in the file
    row = p.read_text().splitlines()[1].split(",")
    assert np.allclose([float(x) for x in row[5].split()], ests[0].pose[:3, 3] * 1000, atol=1e-3)
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="header"):
        B.read_results(tmp_path / "bad.csv")
    (tmp_path / "bad2.csv").write_text("scene_id,im_id,obj_id,score,R,t,time\n1,0,1,0.5,1 0 0,0 0 0,1\n")
    with pytest.raises(InputError, match="R needs 9"):
        B.read_results(tmp_path / "bad2.csv")
