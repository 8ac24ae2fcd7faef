"""The synthetic generator: placements that touch without colliding, and a readable BOP dataset."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from perch_jax.data import bop as B
from perch_jax.data.synth import SynthConfig, generate, place
from perch_jax.errors import InputError, NotFoundError
from perch_jax.geometry.models import find_ycbv
from perch_jax.scene.support import estimate_table
from tests.conftest import plane_error

# -- depth files -------------------------------------------------------------------------------


# -- placement and the generator ----------------------------------------------------------------


def test_placement_touches_without_collisions(demo_models):
    from perch_jax.data.synth import _footprint, _item, _sat_overlap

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


def test_top_down_rolled_realsense_views_with_objects_off_the_plane(tmp_path):
    """``perch-jax synth --elevation 80-90 --roll 180 --sensor realsense --rest-jitter 8,6
    --resolution 1280x720``: a 1280x720 frame with the D435's intrinsics, the written camera looks
    down within the elevation range, the objects sit off the plane within the jitter, and the
    table is still found with no hint of "up"."""
    from perch_jax.cli.main import main

    rc = main(["synth", "--out", str(tmp_path), "--scenes", "1", "--models", "demo", "--seed", "5", "--elevation", "80-90",
               "--roll", "180", "--sensor", "realsense", "--rest-jitter", "8,6", "--objects", "3",
               "--resolution", "1280x720"])  # fmt: skip
    assert rc == 0
    ds = B.BopDataset(tmp_path)
    cam, _ = ds.camera(1, 0)
    assert ds.depth(1, 0).shape == (720, 1280) and (cam.width, cam.height) == (1280, 720)
    assert np.allclose(cam.K, [[922.5, 0, 640], [0, 922.5, 360], [0, 0, 1]])
    T_ct = ds.table(1, 0)
    fwd = np.linalg.inv(T_ct)[:3, 2]  # the optical axis in the table frame
    assert 79.5 <= math.degrees(math.asin(-fwd[2])) <= 90.0
    lowest = []
    for g in ds.ground_truth(1, 0):
        v = ds.load_model(g.obj_id).mesh.vertices
        T_tm = np.linalg.inv(T_ct) @ g.pose
        lowest.append((v @ T_tm[:3, :3].T + T_tm[:3, 3])[:, 2].min())
    assert max(abs(z) for z in lowest) > 0.0005  # off the plane ...
    assert all(-0.008 - 0.02 <= z <= 0.008 + 1e-6 for z in lowest)  # ... by the lift (tilt adds <= 2 cm below)
    ang, dist, _ = plane_error(estimate_table(ds.observation(1, 0)), T_ct)
    assert ang < 1.0 and dist < 0.003
    for argv, field in [
        (["--elevation", "50-95"], "elevation"),
        (["--roll", "200"], "roll"),
        (["--rest-jitter", "1"], "rest_jitter"),
        (["--resolution", "1280"], "resolution"),
        (["--resolution", "20x10"], "resolution"),
        (["--distance", "0.1-0.5"], "distance"),
        (["--depth-bias", "-1"], "depth_bias"),
    ]:
        assert main(["synth", "--out", str(tmp_path / "x"), "--scenes", "1", *argv]) == 2, field


@pytest.mark.skipif(find_ycbv() is None, reason="needs ../shared/ycbv")
def test_top_down_wide_view_of_a_wall_cut_in_two_by_the_table(tmp_path):
    """Scene 4 of ``perch-jax synth --seed 11 --elevation 55-90 --roll 180 --sensor realsense
    --resolution 1280x720`` (the 1280x720 benchmark set): from above, the table hides the middle
    of the wall behind it, and the wall's far piece, standing on the floor, once made the floor
    the "table" (every object then reported not found). Each wall-sized piece of a vertical plane
    is now a wall: the table is found."""
    from perch_jax.cli.main import main

    argv = ["synth", "--out", str(tmp_path), "--scenes", "4", "--models", "ycbv", "--seed", "11", "--elevation", "55-90",
            "--roll", "180", "--sensor", "realsense", "--resolution", "1280x720"]  # fmt: skip
    assert main(argv) == 0
    ds = B.BopDataset(tmp_path)
    ang, dist, _ = plane_error(estimate_table(ds.observation(4, 0)), ds.table(4, 0))
    assert ang < 1.0 and dist < 0.003, (ang, dist)


def test_stacked_scenes_have_objects_in_free_poses_touching_others(tmp_path):
    """``scene="stacked"``: in every scene at least one modelled object lies tilted away from all
    of its resting poses, touching another object or the table (closest surface within 2 mm) and
    not sunk into any (no surface sample more than 2 mm inside another mesh), per trimesh's
    proximity queries on the written BOP models and ground truth."""
    import trimesh

    root = tmp_path / "stacked"
    cfg = SynthConfig(
        scenes=1, objects=(4, 4), clutter=(0, 0), models="demo", seed=3, wall_probability=0.0, width=320, height=240, scene="stacked"
    )
    generate(root, cfg)
    ds = B.BopDataset(root)
    with pytest.raises(InputError, match="scene"):
        generate(tmp_path / "bad", SynthConfig(scenes=1, models="demo", scene="heap"))
    for s in ds.scene_ids():
        T_ct = ds.table(s, 0)
        gts = ds.ground_truth(s, 0)
        world = {}
        for g in gts:
            m = ds.load_model(g.obj_id)
            w = m.mesh.copy()
            w.apply_transform(np.linalg.inv(T_ct) @ g.pose)  # table frame, +z up, table top at z = 0
            world[g.obj_id] = (m, w)
        free = 0
        for g in gts:
            m, w = world[g.obj_id]
            up = (np.linalg.inv(T_ct) @ g.pose)[:3, :3].T @ [0, 0, 1]  # table-up in the model frame
            rest_ups = [T[:3, :3].T @ [0, 0, 1] for T in m.resting.transforms]
            if min(math.degrees(math.acos(np.clip(up @ r, -1, 1))) for r in rest_ups) < 15:
                continue  # at rest (in one of its resting poses)
            free += 1
            pts = np.concatenate([w.vertices, trimesh.sample.sample_surface(w, 400, seed=0)[0]])
            near = float(pts[:, 2].min())  # to the table
            for o, (_, wo) in world.items():
                if o == g.obj_id:
                    continue
                # both ways: the contact is one mesh's vertex on the other's surface
                near = min(near, float(trimesh.proximity.closest_point(wo, pts)[1].min()))
                near = min(near, float(trimesh.proximity.closest_point(w, wo.vertices)[1].min()))
                depth_inside = trimesh.proximity.signed_distance(wo, pts)  # > 0 inside
                assert depth_inside.max() < 0.002, (s, g.obj_id, o, depth_inside.max())
            assert near < 0.002, (s, g.obj_id, near)
            assert pts[:, 2].min() > -0.002  # not through the table
        assert free >= 1, s
