"""Training-free correspondences from FPFH descriptors (perch_jax.estimation.descriptors).

- normals: PCA normals against the analytic normals of a sphere and a plane, turned to the view;
- fpfh: against Open3D's compute_fpfh_feature (Open3D is a dev dependency, used only here as an
  independent reference) on the same points and normals. They agree bin for bin to float32
  rounding (max abs difference < 1e-4 on histograms whose blocks sum to 100-200; measured 7.6e-6)
  on a box, a cylinder and a YCB-V mesh, with the faces' normals and with PCA normals. Exact
  agreement needs the pair features' dot products summed in Eigen's order (x, y, z): on flat
  patches the test that picks a pair's source point compares two numbers equal to the last bit,
  and einsum's rounding flipped it for 4-28 % of the points (mirrored f2 bins);
- geometric(): scenes ray-cast from a 160x120 pinhole camera at the origin (the object 0.6 m
  away, 5 random rotations), alone or with clutter (a table plane and uniform noise, together
  about six times as many voxels as the object's). On 003_cracker_box / 005_tomato_soup_can /
  035_power_drill the mean share of matches within 1.5 cm of the truth over poses 0-2 measured
  (matching the same scene points to random model points in brackets):
      default, clean     0.076 (0.0066) / 0.151 (0.026) / 0.097 (0.013)
      default, clutter   0.024 (0.0013) / 0.149 (0.026) / 0.099 (0.013)
      mutual,  clean     0.080 (0.0067) / 0.127 (0.027) / 0.185 (0.013)
      mutual,  clutter   0.092 (0.0062) / 0.119 (0.026) / 0.228 (0.013)
  and the test asks for 3 times random (the smallest margin, the can's, is 1.5). The 2000
  RANSAC candidates held a pose within 1 cm and 10 degrees in 4 of the 15 cluttered views with
  the mutual check (2 / 1 / 1 of 5 per model, with 21 and 30 / 10 / 26 such candidates; without
  the check also 4: 0 / 3 / 1): the test asks for 3. FPFH is weak on boxes and bodies of
  revolution, whose flat and cylindrical patches all look alike, and single views cut the
  neighbourhoods at the silhouette; inlier ratios of 2-45 % by view are what a local descriptor
  gives here, enough for RANSAC on some views, not on most.
- ppf(), ppf_poses() (Point Pair Features, Drost et al. 2010): the feature of a pair by hand; the
  pose T_s^-1 R_x(alpha_s - alpha_m) T_m of a moved pair is the motion, exactly; the vectorised
  votes (sparse and dense keys) equal loops over the pairs; clean views of an asymmetric shape
  give the pose within 1 cm / 5 degrees (measured 1.3 mm / 1.2 deg at most); on the cluttered
  views above the 100 best matches are right 14-78 times as often as random matching.
"""

from __future__ import annotations

import types

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from perch_jax.errors import InputError
from perch_jax.estimation.descriptors import estimate_normals, fpfh, geometric, voxel_down
from perch_jax.estimation.ppf import ppf, ppf_feature, ppf_model, ppf_poses
from perch_jax.estimation.ransac import ransac_candidates
from perch_jax.geometry.models import _diameter, check_mesh, find_ycbv, read_mesh

YCBV = find_ycbv()
MODELS = ["003_cracker_box", "005_tomato_soup_can", "035_power_drill"]
INLIER_M = 0.015


def _open3d():
    try:
        from perch_jax.scoring.baseline import import_open3d

        return import_open3d()
    except (ImportError, OSError) as e:
        pytest.skip(f"open3d is not available: {e}")


def _ycbv_mesh(name: str) -> trimesh.Trimesh:
    if YCBV is None or not (YCBV / f"{name}.ply").exists():
        pytest.skip("YCB-V meshes not found (../shared/ycbv/models)")
    return check_mesh(read_mesh(YCBV / f"{name}.ply"), "m")[0]


_MODELS: dict = {}


def _model(name: str):
    """What geometric() reads of an ObjectModel (name, mesh in metres, diameter), without
    load_model's preprocessing (volume grid, resting poses: a minute per mesh on a fresh cache)."""
    if name not in _MODELS:
        mesh = _ycbv_mesh(name)
        _MODELS[name] = types.SimpleNamespace(name=name, mesh=mesh, diameter=_diameter(mesh.vertices))
    return _MODELS[name]


def _pose(seed: int) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = [0.02, -0.01, 0.6]
    return T


def _view(mesh: trimesh.Trimesh, pose: np.ndarray, f: float = 300.0, w: int = 160, h: int = 120) -> np.ndarray:
    """(N, 3) camera-frame first hits of a w x h pinhole camera at the origin (looking along +z)
    on ``mesh`` placed at ``pose`` (camera-from-model)."""
    j, i = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    rays = np.stack([(j - w / 2) / f, (i - h / 2) / f, np.ones_like(j)], -1).reshape(-1, 3)
    R, t = pose[:3, :3], pose[:3, 3]
    origins = np.tile(-R.T @ t, (len(rays), 1))
    loc, _, _ = mesh.ray.intersects_location(origins, rays @ R, multiple_hits=False)
    return loc @ R.T + t


def _clutter(rng: np.random.Generator, centre: np.ndarray) -> np.ndarray:
    """A tilted table plane under and behind the object (1500 points) and 300 uniform points
    within 20 cm of it."""
    u, v = rng.uniform(-0.25, 0.25, (2, 1500))
    plane = np.stack([u, 0.12 + 0.3 * v, centre[2] + 0.15 + 0.5 * v], 1)
    return np.concatenate([plane, centre + rng.uniform(-0.2, 0.2, (300, 3))])


_SCENES: dict = {}


def _scene(name: str, seed: int, clutter: bool):
    """(pose, scene points) of model ``name`` at _pose(seed), with or without clutter."""
    key = (name, seed)
    if key not in _SCENES:
        pose = _pose(seed)
        vis = _view(_model(name).mesh, pose)
        _SCENES[key] = (pose, vis, np.concatenate([vis, _clutter(np.random.default_rng(seed), pose[:3, 3])]))
    pose, vis, full = _SCENES[key]
    return pose, (full if clutter else vis)


def _inliers(corr, pose) -> np.ndarray:
    truth = corr.model_points @ pose[:3, :3].T + pose[:3, 3]
    return np.linalg.norm(truth - corr.scene_points, axis=1) < INLIER_M


def _random_inlier_ratio(mesh, pose, scene_points) -> float:
    """The inlier ratio of matching the same scene points to model points drawn at random: the
    share of (scene point, surface point) pairs within INLIER_M at the true pose."""
    surf = trimesh.sample.sample_surface(mesh, 4000, seed=5)[0] @ pose[:3, :3].T + pose[:3, 3]
    near = cKDTree(surf).query_ball_point(scene_points, INLIER_M, return_length=True)
    return float(np.mean(near) / len(surf))


def _pose_errors(T: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B,) translation errors (m) and rotation errors (degrees) of candidates T (B, 4, 4)."""
    te = np.linalg.norm(T[:, :3, 3] - pose[:3, 3], axis=1)
    c = (np.einsum("bij,ij->b", T[:, :3, :3], pose[:3, :3]) - 1) / 2
    return te, np.degrees(np.arccos(np.clip(c, -1, 1)))


# ---------------------------------------------------------------------------------------------
# voxel_down, estimate_normals


def test_voxel_down_is_the_mean_per_voxel():
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.05, 0.05, (3000, 3))
    n = rng.normal(size=(3000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    q, qn = voxel_down(p, 0.02, n)
    keys = {tuple(k) for k in np.floor(p / 0.02).astype(int)}
    assert len(q) == len(keys) == len(qn)
    # brute force for every voxel
    k = np.floor(p / 0.02).astype(int)
    got = {tuple(np.floor(x / 0.02).astype(int)): (x, y) for x, y in zip(q, qn)}
    for key in list(keys)[:50]:
        m = np.all(k == key, axis=1)
        np.testing.assert_allclose(got[key][0], p[m].mean(0), atol=1e-12)
        s = n[m].sum(0)
        np.testing.assert_allclose(got[key][1], s / np.linalg.norm(s), atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(qn, axis=1), 1.0)
    assert voxel_down(p + 1.0, 10.0).shape == (1, 3)


def test_normals_of_a_sphere_and_a_plane_face_the_viewpoint():
    rng = np.random.default_rng(1)
    # a sphere of radius 5 cm at 0.5 m: normals radial, turned towards the camera at the origin
    c = np.array([0.0, 0.0, 0.5])
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n = estimate_normals(c + 0.05 * d, k=16)
    cos = np.einsum("ni,ni->n", n, d)
    ray = c + 0.05 * d
    facing = np.einsum("ni,ni->n", d, -ray / np.linalg.norm(ray, axis=1, keepdims=True))  # cos(radial normal, to camera)
    np.testing.assert_allclose(np.abs(cos), 1.0, atol=0.01)
    clear = np.abs(facing) > 0.05  # on the silhouette (normal across the ray) either side is right
    assert clear.mean() > 0.9
    assert np.all(np.sign(cos[clear]) == np.sign(facing[clear]))
    # a tilted plane with 0.2 mm noise: one normal, on the camera's side
    normal = np.array([0.3, -0.2, -1.0]) / np.linalg.norm([0.3, -0.2, -1.0])
    a, b = np.linalg.svd(normal[None])[2][1:]
    uv = rng.uniform(-0.1, 0.1, (2000, 2))
    p = np.array([0.0, 0.0, 0.7]) + uv[:, :1] * a + uv[:, 1:] * b + rng.normal(0, 2e-4, (2000, 1)) * normal
    n = estimate_normals(p, k=16)
    assert np.all(n @ normal > 0.99)  # normal points from the plane towards the origin
    n = estimate_normals(p, k=16, viewpoint=(0.0, 0.0, 2.0))
    assert np.all(n @ normal < -0.99)


# ---------------------------------------------------------------------------------------------
# fpfh against Open3D


def _shape(name: str) -> trimesh.Trimesh:
    if name == "box":
        return trimesh.creation.box((0.1, 0.15, 0.2))
    if name == "cylinder":
        return trimesh.creation.cylinder(radius=0.04, height=0.12, sections=64)
    return _ycbv_mesh(name)


@pytest.mark.parametrize("shape", ["box", "cylinder", "035_power_drill"])
@pytest.mark.parametrize("normals", ["faces", "pca"])
def test_fpfh_is_open3ds(shape, normals):
    o3d = _open3d()
    mesh = _shape(shape)
    pts, fi = trimesh.sample.sample_surface(mesh, 1500, seed=1)
    n = mesh.face_normals[fi] if normals == "faces" else estimate_normals(pts, 16, (0.0, 0.0, 0.6))
    for radius, max_nn in ((0.02, 100), (0.04, 30)):
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        cloud.normals = o3d.utility.Vector3dVector(n)
        ref = o3d.pipelines.registration.compute_fpfh_feature(cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
        ref = np.asarray(ref.data).T
        ours = fpfh(pts, n, radius, max_nn)
        assert ours.shape == (1500, 33) and ours.dtype == np.float32
        assert np.abs(ours - ref).max() < 1e-4, (radius, max_nn, np.abs(ours - ref).max())
        has = ref.any(1)
        np.testing.assert_allclose(ours[has].reshape(-1, 3, 11).sum(2), ref[has].reshape(-1, 3, 11).sum(2), atol=1e-3)


def test_fpfh_edge_cases_and_speed():
    import time

    # an isolated point has the zero vector; a pair's blocks each sum to 200 (SPFH + weighted)
    p = np.array([[0, 0, 0], [0.001, 0, 0], [1.0, 1.0, 1.0]])
    n = np.array([[0, 0, 1.0], [0, 1.0, 0], [0, 0, 1.0]])
    f = fpfh(p, n, 0.01)
    assert not f[2].any()
    np.testing.assert_allclose(f[:2].reshape(2, 3, 11).sum(2), 200.0, rtol=1e-6)
    # 5000 points, 100 neighbours each: well under 2 s
    mesh = trimesh.creation.icosphere(4, 0.1)
    pts, fi = trimesh.sample.sample_surface(mesh, 5000, seed=2)
    t = time.perf_counter()
    fpfh(pts, mesh.face_normals[fi], 0.03, 100)
    assert time.perf_counter() - t < 2.0


# ---------------------------------------------------------------------------------------------
# geometric()


def test_geometric_rejects_bad_scene_points():
    m = types.SimpleNamespace(name="box", mesh=trimesh.creation.box((0.1, 0.1, 0.1)), diameter=0.17)
    for bad in (np.zeros((2, 3)), np.array([[0, 0, np.nan]] * 5), np.zeros((5, 2)), np.full((5, 3), np.inf)):
        with pytest.raises(InputError) as e:
            geometric(m, bad)
        assert e.value.field == "scene_points"
    with pytest.raises(InputError):
        geometric(m, np.zeros((50, 3)) + [0, 0, 0.5])  # one voxel


@pytest.mark.parametrize("name", MODELS)
def test_geometric_matches_are_right_far_more_often_than_random(name):
    model = _model(name)
    for mutual in (False, True):
        for clutter in (False, True):
            ratios, randoms = [], []
            for seed in range(3):
                pose, scene = _scene(name, seed, clutter)
                corr = geometric(model, scene, mutual=mutual)
                assert corr.source == "fpfh" and corr.model == name and corr.inlier is None
                assert 3 <= len(corr) <= 300 and corr.model_points.shape == corr.scene_points.shape == (len(corr), 3)
                ratios.append(_inliers(corr, pose).mean())
                randoms.append(_random_inlier_ratio(model.mesh, pose, corr.scene_points))
            assert np.mean(ratios) > 3 * np.mean(randoms), (mutual, clutter, ratios, randoms)
    # repeatable: a fixed sampling seed by default
    pose, scene = _scene(name, 0, True)
    a, b = geometric(model, scene), geometric(model, scene)
    np.testing.assert_array_equal(a.model_points, b.model_points)


def test_geometric_ransac_candidates_hold_the_true_pose_in_several_views():
    """With clutter and the mutual check, over 3 models x 5 poses: views whose 2000 candidates
    hold one within 1 cm and 10 degrees of the truth (measured 4 of 15)."""
    if YCBV is None:
        pytest.skip("YCB-V meshes not found (../shared/ycbv/models)")
    hits = []
    for name in MODELS:
        for seed in range(5):
            pose, scene = _scene(name, seed, True)
            corr = geometric(_model(name), scene, mutual=True)
            T, _ = ransac_candidates(corr, 2000, np.random.default_rng(1))
            te, re = _pose_errors(T, pose)
            hits.append(int(np.sum((te < 0.01) & (re < 10.0))))
    assert sum(h > 0 for h in hits) >= 3, hits


# ---------------------------------------------------------------------------------------------
# ppf(), ppf_poses(): Point Pair Features (Drost et al. 2010)


def _two_boxes():
    """A shape without rotational symmetry: a 12 x 8 x 5 cm box with a 4 x 4 x 6 cm box on its
    top face, off centre along x."""
    a = trimesh.creation.box((0.12, 0.08, 0.05))
    b = trimesh.creation.box((0.04, 0.04, 0.06))
    b.apply_translation((0.04, 0.0, 0.055))
    mesh = trimesh.util.concatenate([a, b])
    return types.SimpleNamespace(name="two_boxes", mesh=mesh, diameter=_diameter(mesh.vertices))


def _top_facing_pose(seed: int) -> np.ndarray:
    """_pose(seed)'s kind of pose, turned so that the model's +z (the small box's side) faces the
    camera: views that show what tells the shape's symmetric poses apart."""
    T = _pose(seed)
    to_cam = -T[:3, 3] / np.linalg.norm(T[:3, 3])
    if T[:3, 2] @ to_cam < 0.3:
        axis = np.cross(T[:3, 2], to_cam)
        ang = np.arccos(np.clip(T[:3, 2] @ to_cam, -1, 1)) - np.arccos(0.6)
        T[:3, :3] = Rotation.from_rotvec(axis / np.linalg.norm(axis) * ang).as_matrix() @ T[:3, :3]
    return T


def test_ppf_feature_of_a_pair_by_hand():
    # d = (3, 0, 4) cm: |d| = 5 cm, n1 = z at acos(4/5) to it, n2 = x at acos(3/5), n1 _|_ n2
    F = ppf_feature([0, 0, 0], [0, 0, 1.0], [0.03, 0, 0.04], [1.0, 0, 0])
    np.testing.assert_allclose(F, [0.05, np.arccos(0.8), np.arccos(0.6), np.pi / 2], atol=1e-12)
    # the pair the other way round: d reversed, so the angles to it are pi minus the swapped ones
    F = ppf_feature([0.03, 0, 0.04], [1.0, 0, 0], [0, 0, 0], [0, 0, 1.0])
    np.testing.assert_allclose(F, [0.05, np.pi - np.arccos(0.6), np.pi - np.arccos(0.8), np.pi / 2], atol=1e-12)
    # invariant to a rigid motion of both points
    rng = np.random.default_rng(0)
    p1, p2 = rng.normal(size=(2, 50, 3)) * 0.1
    n1, n2 = (x / np.linalg.norm(x, axis=1, keepdims=True) for x in rng.normal(size=(2, 50, 3)))
    R = Rotation.random(random_state=1).as_matrix()
    t = np.array([0.1, -0.2, 0.7])
    np.testing.assert_allclose(ppf_feature(p1 @ R.T + t, n1 @ R.T, p2 @ R.T + t, n2 @ R.T), ppf_feature(p1, n1, p2, n2), atol=1e-9)


def test_ppf_pose_of_a_pair_is_the_motion_that_moved_it():
    """T = T_s^-1 R_x(alpha_s - alpha_m) T_m recovers a rigid motion G from any pair (m_r, m_i)
    and its image (G m_r, G m_i), the normals moved with it: the alpha difference is invariant."""
    from perch_jax.estimation.ppf import _alpha, _ppf_pose, _to_x

    rng = np.random.default_rng(2)
    n = rng.normal(size=(40, 3))
    n = np.concatenate([n, [[1.0, 0, 0], [-1.0, 0, 0]]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    R = _to_x(n)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, n), np.tile([1.0, 0, 0], (len(n), 1)), atol=1e-12)
    np.testing.assert_allclose(R @ np.transpose(R, (0, 2, 1)), np.tile(np.eye(3), (len(n), 1, 1)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    m_r, m_i = rng.normal(size=(2, len(n), 3)) * 0.05
    G = np.eye(4)
    G[:3, :3] = Rotation.random(random_state=3).as_matrix()
    G[:3, 3] = [0.05, 0.02, 0.7]
    s_r, s_i, s_n = m_r @ G[:3, :3].T + G[:3, 3], m_i @ G[:3, :3].T + G[:3, 3], n @ G[:3, :3].T
    Rs = _to_x(s_n)
    alpha = _alpha(Rs, s_i - s_r) - _alpha(R, m_i - m_r)
    mdl = types.SimpleNamespace(points=m_r, R=R)
    T = _ppf_pose(mdl, s_r, Rs, np.arange(len(n)), alpha)
    np.testing.assert_allclose(T, np.tile(G, (len(n), 1, 1)), atol=1e-9)


def _brute_force_votes(mdl, s, sn, refs):
    """Per reference the peak of Drost's accumulator, by loops over the pairs: (R,) votes."""
    from perch_jax.estimation.ppf import _alpha_bins, _ppf_keys, _to_x

    M = len(mdl.points)
    i, j = np.nonzero(~np.eye(M, dtype=bool))
    F = ppf_feature(mdl.points[i], mdl.normals[i], mdl.points[j], mdl.normals[j])
    ok = F[:, 0] <= mdl.diameter
    i, j, F = i[ok], j[ok], F[ok]
    mkey = _ppf_keys(F, mdl.step, mdl.astep, mdl.nd, mdl.na)
    mq = _alpha_bins(mdl.R[i], mdl.points[j] - mdl.points[i], mdl.astep, mdl.nA)
    table: dict = {}
    for k, r, q in zip(mkey, i, mq):
        table.setdefault(int(k), []).append((int(r), int(q)))
    out = []
    for r in refs:
        acc = np.zeros((M, mdl.nA), int)
        Rr = _to_x(sn[r][None])[0]
        for jj in range(len(s)):
            if jj == r or np.linalg.norm(s[jj] - s[r]) > mdl.diameter:
                continue
            k = int(_ppf_keys(ppf_feature(s[r], sn[r], s[jj], sn[jj]), mdl.step, mdl.astep, mdl.nd, mdl.na))
            qs = int(_alpha_bins(Rr[None], (s[jj] - s[r])[None], mdl.astep, mdl.nA)[0])
            for mr, qm in table.get(k, ()):
                acc[mr, (qs - qm) % mdl.nA] += 1
        out.append(acc.max())
    return np.array(out)


@pytest.mark.parametrize("heavy", [0.0, 0.05])
def test_ppf_votes_are_drosts_sparse_and_dense(heavy):
    """The vectorised voting (sparse lookups, and with heavy > 0 its keys of most pairs voted by
    a circular correlation along alpha) counts what loops over every pair count."""
    from perch_jax.estimation.ppf import PPFModel, _ppf_vote

    rng = np.random.default_rng(4)
    mesh = trimesh.creation.box((0.06, 0.04, 0.03))
    pts, fi = trimesh.sample.sample_surface_even(mesh, 400, seed=4)
    pts = np.asarray(pts)
    mdl = PPFModel(pts, mesh.face_normals[fi], 0.08, 0.012, 30, heavy)
    assert (mdl.H > 0) == (heavy > 0)
    pose = _pose(5)
    scene = np.concatenate([_view(mesh, pose, w=60, h=45), rng.uniform(-0.05, 0.05, (40, 3)) + pose[:3, 3]])
    s, sn, refs, _, mref, alpha, votes = _ppf_vote(mdl, scene, 7, None, 8)
    assert len(refs) == len(votes) >= 5
    np.testing.assert_array_equal(votes, _brute_force_votes(mdl, s, sn, refs))
    assert np.all((alpha >= 0) & (alpha < 2 * np.pi)) and np.all((mref >= 0) & (mref < len(pts)))


def test_ppf_poses_recover_clean_views():
    """Ray-cast views of an asymmetric shape (the side that tells it apart in view): the
    best-voted pose within 1 cm and 5 degrees of the truth (measured at most 1.3 mm, 1.2 deg,
    with strided and with random references). Views that hide the small box have a second,
    turned pose as good (a single view's symmetry), which is why the views face it."""
    model = _two_boxes()
    for seed in range(3):
        pose = _top_facing_pose(seed)
        scene = _view(model.mesh, pose)
        T, votes = ppf_poses(model, scene)
        assert T.shape == (len(votes), 4, 4) and np.all(np.diff(votes) <= 0)
        te, re = _pose_errors(T[:1], pose)
        assert te[0] < 0.01 and re[0] < 5.0, (seed, te, re)
    T, _ = ppf_poses(model, scene, rng=np.random.default_rng(0))  # references drawn at random
    te, re = _pose_errors(T[:1], pose)
    assert te[0] < 0.01 and re[0] < 5.0, ("rng", te, re)
    a, b = ppf(model, scene), ppf(model, scene)  # repeatable: strided references
    np.testing.assert_array_equal(a.model_points, b.model_points)
    np.testing.assert_array_equal(a.scene_points, b.scene_points)


@pytest.mark.parametrize("name", MODELS)
def test_ppf_matches_are_right_far_more_often_than_random(name):
    """Cluttered ray-cast views (_scene, poses 0-1): the 100 best PPF matches are within 1.5 cm of
    the truth far more often than random matching of the same scene points (measured over poses
    0-2: 0.48 / 0.38 / 0.64 against 0.0062 / 0.027 / 0.010, 14-78 times; all <= 400 matches:
    0.13 / 0.095 / 0.18); the test asks for 5 times and 0.15."""
    model = _model(name)
    ratios, randoms = [], []
    for seed in range(2):
        pose, scene = _scene(name, seed, True)
        corr = ppf(model, scene, max_matches=100)
        assert corr.source == "ppf" and corr.model == name and corr.inlier is None
        assert 3 <= len(corr) <= 100 and corr.model_points.shape == corr.scene_points.shape == (len(corr), 3)
        ratios.append(_inliers(corr, pose).mean())
        randoms.append(_random_inlier_ratio(model.mesh, pose, corr.scene_points))
    assert np.mean(ratios) > 5 * np.mean(randoms) and np.mean(ratios) > 0.15, (ratios, randoms)


def test_ppf_caches_the_model_side_and_rejects_bad_input():
    from perch_jax.estimation import ppf as D

    model = _two_boxes()
    m1 = ppf_model(model)
    assert ppf_model(model) is m1 and ppf_model(model, voxel=0.01) is not m1
    twin = types.SimpleNamespace(name="twin", mesh=model.mesh.copy(), diameter=model.diameter)
    assert ppf_model(twin) is m1  # keyed by the mesh's content, not the object
    hashed = types.SimpleNamespace(name="h", mesh=model.mesh, diameter=model.diameter, content_hash="abc")
    assert ppf_model(hashed) is not m1 and ppf_model(hashed) is ppf_model(hashed)
    assert D.PPF_VOXEL * model.diameter == pytest.approx(m1.step)
    for bad in (np.zeros((2, 3)), np.array([[0, 0, np.nan]] * 5), np.zeros((5, 2))):
        with pytest.raises(InputError) as e:
            ppf(model, bad)
        assert e.value.field == "scene_points"
    with pytest.raises(InputError):
        ppf(model, np.zeros((50, 3)) + [0, 0, 0.5])  # one voxel
    with pytest.raises(InputError) as e:
        ppf(model, _view(model.mesh, _top_facing_pose(0)), max_matches=2)
    assert e.value.field == "max_matches"
