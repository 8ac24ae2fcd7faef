"""Object models: loading, units, validation errors, render mesh error, symmetry, resting poses, cache."""

from __future__ import annotations

import logging
import math
import time

import numpy as np
import pytest
import trimesh

from perch_jax.errors import InputError
from perch_jax.geometry.models import forget_loaded, load_model
from perch_jax.geometry.shapes import can
from perch_jax.geometry.symmetry import Symmetry


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PERCH_JAX_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def write(mesh, path):
    mesh.export(path)
    return path


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb", "off"])
def test_formats_load_in_metres(tmp_path, cache, ext):
    m = load_model(write(can(), tmp_path / f"can.{ext}"), units="m", render_faces=None)
    assert np.allclose(m.extents, [0.066, 0.066, 0.1], atol=1e-3)
    assert m.render.error["max"] == 0.0  # not decimated


def test_millimetres_explicit_and_inferred(tmp_path, cache, caplog):
    mm = can()
    mm.apply_scale(1000)
    path = write(mm, tmp_path / "can_mm.ply")
    explicit = load_model(path, units="mm", render_faces=None)
    assert np.allclose(explicit.extents, [0.066, 0.066, 0.1], atol=1e-3)
    with caplog.at_level(logging.WARNING, logger="perch_jax.geometry.models"):
        inferred = load_model(path, units="auto", render_faces=None)
    assert inferred.units == "mm" and np.allclose(inferred.extents, explicit.extents)
    assert "inferred" in caplog.text
    with caplog.at_level(logging.WARNING, logger="perch_jax.geometry.models"):
        assert load_model(write(can(), tmp_path / "can_m.ply"), units="auto", render_faces=None).units == "m"


@pytest.mark.parametrize(
    "make, field, message",
    [
        (
            lambda p: p.write_text(
                "ply\nformat ascii 1.0\nelement vertex 0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
            ),
            "model",
            "empty",
        ),
        (lambda p: write(trimesh.Trimesh([[0, 0, 0], [np.nan, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False), p), "model", "NaN"),
        (lambda p: write(trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False), p), "model", "degenerate"),
        (lambda p: write(trimesh.creation.box(extents=(5, 5, 5)), p), "model", "more than"),
        (lambda p: write(trimesh.creation.box(extents=(0.001, 0.001, 0.001)), p), "model", "less than"),
        (lambda p: write(trimesh.creation.box(extents=(3, 3, 3)), p), "model.units", "cannot infer"),
    ],
    ids=["empty", "nan", "degenerate", "oversized", "tiny", "ambiguous-units"],
)
def test_bad_meshes_are_refused_with_the_field(tmp_path, cache, make, field, message):
    path = tmp_path / "bad.ply"
    make(path)
    units = "auto" if "units" in field else "m"
    with pytest.raises(InputError) as e:
        load_model(path, units=units)
    assert e.value.field == field and message in str(e.value)


def test_missing_unsupported_and_corrupt_files(tmp_path, cache):
    with pytest.raises(InputError, match="no such file") as e:
        load_model(tmp_path / "nope.ply", units="m")
    assert e.value.field == "model.path"
    (tmp_path / "x.fbx").write_text("x")
    with pytest.raises(InputError, match="unsupported mesh format"):
        load_model(tmp_path / "x.fbx", units="m")
    (tmp_path / "broken.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nproperty float x\nend_header\n\x00\x01"
    )
    with pytest.raises(InputError) as e:
        load_model(tmp_path / "broken.ply", units="m")
    assert e.value.field in ("model.path", "model")


def test_too_many_faces_is_refused(cache, monkeypatch):
    import perch_jax.geometry.models as M

    monkeypatch.setattr(M, "MAX_FACES", 100)
    with pytest.raises(InputError, match="more than the limit"):
        load_model(vertices=trimesh.creation.icosphere(3, 0.05).vertices, faces=trimesh.creation.icosphere(3, 0.05).faces, units="m")


def test_decimation_reports_a_measured_error(ycbv_dir, cache):
    m = load_model(ycbv_dir / "006_mustard_bottle.ply", units="m", render_faces=500)
    err = m.render.error
    assert err["faces_in"] > 10000 and 450 <= err["faces_out"] <= 520
    # measured both ways against the original surface; small for a 500-face bottle
    assert 0 < err["mean"] < err["p95"] <= err["max"] < 10.0
    # an independent check of the reported mean: distances from original vertices to the render mesh
    _, d, _ = trimesh.proximity.closest_point(trimesh.Trimesh(m.render.vertices, m.render.faces), m.mesh.vertices[::20])
    assert abs(d.mean() * 1000 - err["mean"]) < 0.5


def test_symmetry_parsing_and_yaw_periods():
    assert Symmetry.parse("none").kind == "none"
    s = Symmetry.parse("discrete:4:0,0,1")
    assert s.order == 4 and s.yaw_period(np.eye(3)) == pytest.approx(math.pi / 2)
    c = Symmetry.parse("continuous")
    assert c.yaw_period(np.eye(3)) == 0.0
    lying = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])  # model z axis now horizontal
    assert c.yaw_period(lying) == pytest.approx(2 * math.pi)
    R = s.rotations()
    assert len(R) == 4 and np.allclose(R[1] @ R[1] @ R[1] @ R[1], np.eye(3))
    for bad, field in [
        ("discrete", "symmetry"),
        ("discrete:1", "symmetry.order"),
        ("spiral", "symmetry.kind"),
        ("continuous:0,0,0", "symmetry.axis"),
    ]:
        with pytest.raises(InputError) as e:
            Symmetry.parse(bad)
        assert e.value.field == field


def test_resting_poses_merge_the_facets_of_a_lying_can(demo_paths, cache):
    m = load_model(demo_paths["can"], units="m")
    # 48 side facets + 2 caps of the convex hull -> lying and standing
    assert len(m.resting) == 2
    ups = [T[:3, :3].T @ [0, 0, 1] for T in m.resting.transforms]
    assert sorted(abs(u[2]) > 0.99 for u in ups) == [False, True]
    assert m.resting.probabilities.sum() == pytest.approx(1.0)
    for T in m.resting.transforms:  # lowest point on the table, origin above (0, 0)
        v = m.mesh.vertices @ T[:3, :3].T + T[:3, 3]
        assert v[:, 2].min() == pytest.approx(0.0, abs=1e-9) and np.allclose(T[:2, 3], 0)


def test_box_has_three_resting_poses_and_the_floor_drops_rare_unsteady_ones(demo_paths, cache):
    # every face of a box is steady (it needs well over 15 degrees to tip): a floor keeps all three
    assert len(load_model(demo_paths["box"], units="m").resting) == 3
    assert len(load_model(demo_paths["box"], units="m", resting_floor=0.3).resting) == 3
    # the mug's rarer poses (on its side, on its handle) tip easily: a high floor drops them
    assert len(load_model(demo_paths["mug"], units="m", resting_floor=0.3).resting) < len(load_model(demo_paths["mug"], units="m").resting)


def test_same_up_to_yaw_agrees_with_one_yaw_at_a_time():
    """The batched yaw comparison against a brute force over the same 72 yaws, one KD-tree query
    each: a mug's cloud turned by 40 degrees and shifted matches, the mug lying on its side does
    not, and 30 random pairs of poses give the same answers."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    from perch_jax.geometry.resting import _same_up_to_yaw

    def brute(a, b, tol):
        if abs(a[:, 2].max() - b[:, 2].max()) > 2 * tol:
            return False
        a, b = a - np.r_[a[:, :2].mean(0), 0.0], b - np.r_[b[:, :2].mean(0), 0.0]
        tree = cKDTree(b)
        for ang in np.radians(np.arange(0.0, 360.0, 5.0)):
            R = Rotation.from_euler("z", ang).as_matrix()
            if np.minimum(tree.query(a @ R.T, distance_upper_bound=4 * tol)[0], 4 * tol).mean() <= tol:
                return True
        return False

    mug = trimesh.creation.annulus(r_min=0.035, r_max=0.04, height=0.09)
    mug = trimesh.util.concatenate(
        [mug, trimesh.creation.box(extents=(0.03, 0.01, 0.05), transform=trimesh.transformations.translation_matrix((0.05, 0, 0)))]
    )
    rng = np.random.default_rng(0)
    pts = trimesh.sample.sample_surface(mug, 1500, seed=0)[0]

    def resting(R):
        p = pts @ R.T
        return p - [0, 0, p[:, 2].min()]

    up = resting(np.eye(3))
    tol = 0.003
    turned = up @ Rotation.from_euler("z", 40, degrees=True).as_matrix().T + [0.1, -0.2, 0]
    assert _same_up_to_yaw(up, turned, tol)
    assert not _same_up_to_yaw(up, resting(Rotation.from_euler("x", 90, degrees=True).as_matrix()), tol)
    clouds = [resting(Rotation.random(random_state=k).as_matrix()) for k in range(6)] + [up, turned]
    for _ in range(30):
        i, j = rng.choice(len(clouds), 2)
        assert _same_up_to_yaw(clouds[i], clouds[j], tol) == brute(clouds[i], clouds[j], tol), (i, j)


def test_tipping_angle_of_a_cylinder_hand_computed():
    """Upright, a cylinder of radius r and height h tips at atan(r cos(pi/n) / (h / 2)) (n-gon base)."""
    from perch_jax.geometry.resting import tipping_angle

    r, h, n = 0.05, 0.25, 48
    cyl = trimesh.creation.cylinder(radius=r, height=h, sections=n)
    T = np.eye(4)
    T[2, 3] = h / 2  # standing on z = 0
    assert tipping_angle(cyl, T) == pytest.approx(math.atan2(r * math.cos(math.pi / n), h / 2), rel=1e-6)
    side = np.eye(4)
    side[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    side[2, 3] = r
    assert tipping_angle(cyl, side, contact=1e-6) == 0.0  # on an edge of the 48-gon: a line contact, it rolls
    # within the default 2 mm contact the vertices two steps either side touch: half-width r sin(4 pi / n)
    hand = math.atan2(r * math.sin(4 * math.pi / n), r * math.cos(4 * math.pi / n))
    assert tipping_angle(cyl, side) == pytest.approx(hand, rel=0.05) and tipping_angle(cyl, side) < tipping_angle(cyl, T)


def test_the_steadiest_resting_pose_is_kept_whatever_its_drop_probability():
    """A tall bottle-like cylinder is rarely dropped upright, but people stand it upright: the
    steadiest pose survives any probability floor."""
    from perch_jax.geometry.resting import stable_resting_poses

    tall = trimesh.creation.cylinder(radius=0.035, height=0.24, sections=32)
    rp = stable_resting_poses(tall, floor=0.99)
    ups = [T[:3, :3].T @ [0, 0, 1.0] for T in rp.transforms]
    assert any(abs(u[2]) > 0.99 for u in ups), ups


def test_explicit_resting_poses(demo_paths, cache):
    up = np.eye(3)
    side = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    m = load_model(demo_paths["mug"], units="m", resting_poses=[up, side], resting_probabilities=[3, 1])
    assert m.resting.source == "given" and np.allclose(m.resting.probabilities, [0.75, 0.25])
    with pytest.raises(InputError) as e:
        load_model(demo_paths["mug"], units="m", resting_poses=[np.ones((3, 3))])
    assert e.value.field == "resting_poses[0]"


def test_preprocessing_is_cached_by_content(tmp_path, cache, demo_paths):
    t = time.perf_counter()
    a = load_model(demo_paths["bottle"], units="m")
    first = time.perf_counter() - t
    t = time.perf_counter()
    b = load_model(demo_paths["bottle"], units="m")
    second = time.perf_counter() - t
    assert a.content_hash == b.content_hash and second < first
    assert np.array_equal(a.render.meshlets.tris, b.render.meshlets.tris)
    assert np.array_equal(a.volume.sdf, b.volume.sdf)
    assert len(list((cache / "models").glob("*.npz"))) == 1
    c = load_model(demo_paths["bottle"], units="m", render_faces=300)
    assert c.content_hash != a.content_hash
    # a corrupt cache entry is ignored and rewritten (the copy in memory dropped first)
    forget_loaded()
    for f in (cache / "models").glob("*.npz"):
        f.write_bytes(b"not a zip")
    d = load_model(demo_paths["bottle"], units="m")
    assert d is not a and np.array_equal(d.volume.sdf, a.volume.sdf)


def test_a_file_loaded_again_is_the_same_model_until_its_bytes_or_arguments_change(tmp_path, cache, demo_paths, monkeypatch):
    """load_model keeps what it loaded in memory: the same file, arguments and disk cache give the
    same object without reading the mesh again; new bytes, other arguments, another cache or
    use_cache=False load it afresh."""
    import shutil

    import perch_jax.geometry.models as models

    path = shutil.copy(demo_paths["bottle"], tmp_path / "bottle.ply")
    a = load_model(path, units="m")
    reads, real = [], models.read_mesh
    monkeypatch.setattr(models, "read_mesh", lambda *x, **k: reads.append(1) or real(*x, **k))  # counts, then reads
    assert load_model(path, units="m") is a and not reads
    assert load_model(path, units="m", render_faces=300) is not a and len(reads) == 1
    assert load_model(path, units="m", use_cache=False) is not a and len(reads) == 2
    mesh = trimesh.load(path, force="mesh", process=False)
    mesh.apply_translation([0.001, 0.0, 0.0])
    mesh.export(path)  # new bytes at the same path
    b = load_model(path, units="m")
    assert b is not a and b.content_hash != a.content_hash and len(reads) == 3
    assert load_model(path, units="m") is b and len(reads) == 3
    monkeypatch.setenv("PERCH_JAX_CACHE", str(tmp_path / "other-cache"))
    assert load_model(path, units="m") is not b and len(reads) == 4
    assert len(models._loaded) <= models.LOADED_MAX


def test_volume_grid_matches_trimesh_containment(demo_paths, cache):
    """V(O): sdf <= 0 inside; compared with trimesh's ray-parity containment for a closed mesh."""
    m = load_model(demo_paths["bottle"], units="m")
    rng = np.random.default_rng(0)
    pts = rng.uniform(m.mesh.bounds[0] - 0.01, m.mesh.bounds[1] + 0.01, (4000, 3))
    sdf = m.volume.lookup(pts)
    inside = m.mesh.contains(pts)
    far = np.abs(trimesh.proximity.signed_distance(m.mesh, pts)) > 2 * m.volume.spacing
    assert np.mean((sdf <= 0)[far] == inside[far]) > 0.995


def test_volume_grid_distances_match_trimesh_closest_points(demo_paths, cache):
    """|sdf| at voxel centres within the grid's bound is the distance to the surface: never less
    than trimesh's closest-point distance, to 10 um (it is the distance to surface samples) and, for
    99 % of the voxels, within 1 mm more (the samples' spacing)."""
    from perch_jax.geometry.volume import MAX_DELTA

    m = load_model(demo_paths["bottle"], units="m")
    g = m.volume
    idx = np.argwhere(np.abs(g.sdf) < MAX_DELTA)
    idx = idx[np.random.default_rng(1).choice(len(idx), 3000, replace=False)]
    centres = g.origin + g.spacing * idx
    _, exact, _ = trimesh.proximity.closest_point(m.mesh, centres)
    got = np.abs(g.sdf[tuple(idx.T)])
    assert (got >= exact - 1e-5).all()  # 10 um: float32 and trimesh's own rounding
    assert np.percentile(got - exact, 99) < 1e-3, np.percentile(got - exact, 99)
