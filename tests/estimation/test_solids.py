"""3-D collision tests (estimation.solids) against trimesh's exact signed distances."""

from __future__ import annotations

import os
import pathlib
from types import SimpleNamespace

import numpy as np
import pytest
import trimesh
from scipy.spatial import Delaunay

from perch_jax.estimation import solids
from perch_jax.estimation.footprints import hulls
from perch_jax.geometry.volume import build_volume


def _pose(R=np.eye(3), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _solid(mesh) -> solids.Solid:
    return solids.Solid.of(build_volume(mesh), float(np.linalg.norm(mesh.vertices, axis=1).max()))


def _reference_depth(mesh_b, T_b, pts_a, T_a) -> float:
    """The deepest of a's points inside b, by trimesh's exact signed distance (positive inside)."""
    M = np.linalg.inv(T_b) @ T_a
    q = pts_a @ M[:3, :3].T + M[:3, 3]
    return max(float(trimesh.proximity.signed_distance(mesh_b, q).max()), 0.0)


def test_interior_points_lie_inside_the_mesh():
    mesh = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=48)
    sol = _solid(mesh)
    assert len(sol.points) == solids.SAMPLES
    sd = trimesh.proximity.signed_distance(mesh, sol.points)  # positive inside
    assert sd.min() > -sol.spacing  # on or inside the surface, to within one voxel


def test_depth_inside_matches_trimesh_signed_distance():
    """Two boxes overlapping by o along x: the depth read from the volume grid equals trimesh's
    exact signed distance of the same points to within one voxel, and is about o."""
    a = trimesh.creation.box(extents=(0.08, 0.06, 0.05))
    b = trimesh.creation.box(extents=(0.10, 0.07, 0.06))
    sa, sb = _solid(a), _solid(b)
    for o in (0.004, 0.01, 0.016):
        T_a, T_b = _pose(), _pose(t=(0.04 + 0.05 - o, 0.0, 0.0))
        got = sb.depth_of(T_a[None], sa.points, T_b)[0]
        ref = _reference_depth(b, T_b, sa.points, T_a)
        assert got == pytest.approx(ref, abs=sb.spacing)
        assert ref <= o + 1e-6 and got > o - 2 * sa.spacing - sb.spacing  # the samples reach about o deep
    apart = _pose(t=(0.2, 0.0, 0.0))
    assert sb.depth_of(apart[None], sa.points, _pose())[0] == 0.0


def test_depth_of_reads_every_points_nearest_voxel():
    """``depth_of`` (which reads the grid only for poses whose placed points' box meets the
    solid's inside, one axis at a time) equals the deepest point read one by one from the volume
    grid (``VolumeGrid.lookup``, float64 nearest voxel): a cylinder in a ring's hole, grazing its
    outer wall (0-4 mm in, where a box filter too tight by one voxel is seen), and anywhere near
    it; in a batch and one pose at a time."""
    ring = trimesh.creation.annulus(r_min=0.025, r_max=0.04, height=0.05)
    cyl = trimesh.creation.cylinder(radius=0.015, height=0.06, sections=32)
    vol = build_volume(ring)
    sr, sc = solids.Solid.of(vol, 0.05), _solid(cyl)
    rng = np.random.default_rng(1)
    T = np.stack(
        [_pose(trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3], rng.uniform(-0.1, 0.1, 3)) for _ in range(400)]
    )
    T[:40, :3, 3] = rng.uniform(-0.004, 0.004, (40, 3))  # in the ring's hole: near it, not in it (mostly)
    for k in range(40, 200):  # upright beside the ring's outer wall, reaching 0-4 mm into it: grazing
        a, o = rng.uniform(0, 2 * np.pi), rng.uniform(0.0, 0.004)
        T[k] = _pose(t=((0.04 + 0.015 - o) * np.cos(a), (0.04 + 0.015 - o) * np.sin(a), rng.uniform(-0.02, 0.02)))
    T_ring = np.eye(4)
    got = sr.depth_of(T, sc.points, T_ring)
    M = np.linalg.inv(T_ring) @ T
    q = np.einsum("nij,pj->npi", M[:, :3, :3], sc.points.astype(np.float64)) + M[:, None, :3, 3]
    ref = np.maximum(-vol.lookup(q), 0.0).max(1)
    assert (ref > 0).sum() >= 80 and (ref == 0).sum() >= 80 and ((ref > 0) & (ref < 0.003)).sum() >= 40  # grazing too
    off = np.abs(got - ref) >= 1e-6
    assert off.sum() <= 1, (off.sum(), np.abs(got - ref).max())  # float32 against float64 at a voxel's border: 0 of 400 seen
    one = np.array([sr.depth_of(t[None], sc.points, T_ring)[0] for t in T[:50]])
    np.testing.assert_array_equal(one, got[:50])


def test_colliding_agrees_with_brute_force_trimesh_depths():
    """Random poses of a cylinder about a placed box: ``colliding`` says what the brute-force test
    (trimesh's signed distance of each solid's interior points in the other, both ways) says,
    except within one voxel of the tolerance."""
    cyl = trimesh.creation.cylinder(radius=0.025, height=0.09, sections=48)
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.05))
    sc, sb = _solid(cyl), _solid(box)
    rng = np.random.default_rng(0)
    T = []
    for _ in range(60):
        R = trimesh.transformations.random_rotation_matrix(rng.random(3))[:3, :3]
        T.append(_pose(R, rng.uniform(-0.09, 0.09, 3)))
    T = np.stack(T)
    T_b = _pose(trimesh.transformations.rotation_matrix(0.4, [0, 0, 1])[:3, :3], (0.0, 0.0, 0.0))
    tol = 0.006
    got = solids.colliding(sc, T, [(sb, T_b)], tol)
    ref = np.array([max(_reference_depth(box, T_b, sc.points, t), _reference_depth(cyl, t, sb.points, T_b)) for t in T])
    clear = np.abs(ref - tol) > max(sc.spacing, sb.spacing)
    assert clear.sum() >= 50 and 0 < got.sum() < len(T)  # both answers occur
    np.testing.assert_array_equal(got[clear], ref[clear] > tol)


def test_nested_non_convex_objects_do_not_collide_where_footprints_do():
    """An L-shaped object and a small box in its crook: their convex footprints overlap (the 2-D
    test would prune the pair), their solids are 2.5 cm apart; the same box pushed 1 cm into the
    L collides, and a box resting on top of the L does not."""
    arm1 = trimesh.creation.box(extents=(0.12, 0.03, 0.05), transform=_pose(t=(0.0, -0.045, 0.0)))
    arm2 = trimesh.creation.box(extents=(0.03, 0.09, 0.05), transform=_pose(t=(-0.045, 0.015, 0.0)))
    L = trimesh.util.concatenate([arm1, arm2])  # two touching boxes: x, y in [-0.06, 0.06]
    small = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    sl, ss = _solid(L), _solid(small)
    crook = _pose(t=(0.015, 0.015, -0.005))
    pushed = _pose(t=(-0.02, 0.015, -0.005))  # x in [-0.04, 0]: 1 cm into the arm at x < -0.03
    on_top = _pose(t=(-0.045, 0.015, 0.025 + 0.02 + 0.001))  # 1 mm above the arm's top face
    fp_L = hulls(SimpleNamespace(mesh=L), np.eye(4), np.array([0.0]))[0]
    corner = crook[:2, 3] - 0.02  # the small box's corner nearest the L, 1 cm inside its footprint
    assert Delaunay(fp_L).find_simplex(corner) >= 0 and Delaunay(fp_L).find_simplex(corner - 0.01) >= 0
    got = solids.colliding(ss, np.stack([crook, pushed, on_top]), [(sl, np.eye(4))], 0.006)
    assert got.tolist() == [False, True, False]


def test_a_shell_thinner_than_a_voxel_is_tested_by_the_other_solid():
    """A flat plate (no inside voxel, like YCB's thin-walled bowl) still has points: a box
    through it collides, a box beside it does not."""
    plate = trimesh.Trimesh(
        vertices=[[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.05, 0.05, 0.0], [-0.05, 0.05, 0.0]], faces=[[0, 1, 2], [0, 2, 3]]
    )
    sp = _solid(plate)
    assert len(sp.points) > 0 and not (sp.depth > 0).any()
    sb = _solid(trimesh.creation.box(extents=(0.04, 0.04, 0.04)))
    through, beside = _pose(t=(0.0, 0.0, 0.0)), _pose(t=(0.0, 0.0, 0.03))
    got = solids.colliding(sb, np.stack([through, beside]), [(sp, np.eye(4))], 0.006)
    assert got.tolist() == [True, False]


REAL = pathlib.Path(os.environ.get("PERCH_JAX_REAL", pathlib.Path(__file__).resolve().parents[3] / "shared" / "real"))
FRAMES = [("lmo", 2, 3), ("ycbv", 1, 0), ("ycbv", 2, 0)]


@pytest.mark.parametrize("dataset,scene,im", FRAMES)
def test_annotated_real_scenes_do_not_collide(dataset, scene, im):
    """The shared real frames' annotated objects, pairwise, at the default tolerance: none
    collides (their convex footprints did: LM-O's watering can with the driller and the duck)."""
    if not (REAL / dataset).is_dir():
        pytest.skip(f"{REAL / dataset} absent")
    from perch_jax.data.bop import BopDataset
    from perch_jax.estimation.config import EstimatorConfig

    ds = BopDataset(REAL / dataset)
    gts = ds.ground_truth(scene, im)
    sol = {}
    for g in gts:
        m = ds.load_model(g.obj_id)
        sol[g.obj_id] = solids.Solid.of(m.volume, m.radius)
    tol = EstimatorConfig().collision_tolerance
    for a in gts:
        others = [(sol[b.obj_id], b.pose) for b in gts if b is not a]
        assert not solids.colliding(sol[a.obj_id], a.pose[None], others, tol)[0], a.obj_id
