"""The renderer against an independent reference: Embree ray casts (trimesh + embreex)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from perch_jax.geometry import render as R
from perch_jax.geometry.camera import Camera
from tests.conftest import YCBV_K, embree_depth, random_poses, ycbv_paths


def agreement(ours: np.ndarray, ref: np.ndarray, tol: float = 1e-3) -> tuple[int, int]:
    """(pixels where either hits, of those the ones where both hit and agree within tol)."""
    hit = (ours > 0) | (ref > 0)
    ok = hit & (ours > 0) & (ref > 0) & (np.abs(ours - ref) <= tol)
    return int(hit.sum()), int(ok.sum())


@pytest.mark.parametrize("downsample", [4, 2])
def test_ycbv_meshes_agree_with_embree(ycbv_dir, downsample):
    """All 21 YCB-V meshes at random poses: >= 99.5% of hit pixels within 1 mm of Embree."""
    cam = Camera(*YCBV_K, 640, 480).downsampled(downsample)
    rng = np.random.default_rng(downsample)
    total = good = 0
    worst = (1.0, "")
    for path in ycbv_paths():
        mesh = trimesh.load(path)
        ml = R.build_meshlets(mesh.vertices, mesh.faces, closed=False)
        poses = random_poses(3, rng)
        ours = R.render_full(ml, poses, cam)
        n_mesh = n_ok = 0
        for b in range(len(poses)):
            n, k = agreement(ours[b], embree_depth(mesh, poses[b], cam))
            n_mesh += n
            n_ok += k
        assert n_mesh > 100, f"{path.name}: the object should be in view"
        worst = min(worst, (n_ok / n_mesh, path.name))
        total += n_mesh
        good += n_ok
    assert good / total >= 0.995, f"{good}/{total} pixels agree; worst mesh {worst}"
    assert worst[0] >= 0.99, f"worst mesh {worst}"


def test_generated_shapes_agree_with_embree(demo_paths):
    """Runs without ../shared: the demo objects (including 12-triangle boxes) at 320x240."""
    cam = Camera(*YCBV_K, 640, 480).downsampled(2)
    rng = np.random.default_rng(0)
    for name, path in demo_paths.items():
        mesh = trimesh.load(path)
        ml = R.build_meshlets(mesh.vertices, mesh.faces, closed=False)
        poses = random_poses(3, rng, z=(0.35, 0.9))
        ours = R.render_full(ml, poses, cam)
        for b in range(3):
            n, k = agreement(ours[b], embree_depth(mesh, poses[b], cam))
            assert n > 50 and k / n >= 0.995, f"{name} pose {b}: {k}/{n} pixels agree"


def test_back_face_culling_is_exact_on_a_closed_mesh(demo_paths, camera):
    mesh = trimesh.load(demo_paths["bottle"])
    assert mesh.is_watertight
    ml = R.build_meshlets(mesh.vertices, mesh.faces, closed=False)
    poses = random_poses(6, np.random.default_rng(3))
    cam = camera.downsampled(4)
    a = R.render_full(ml, poses, cam)
    b = R.render_full(dataclasses.replace(ml, closed=True), poses, cam)
    assert np.array_equal(a > 0, b > 0)
    assert np.abs(a - b).max() < 1e-6


def test_composition_by_min_equals_rendering_the_union(demo_paths, camera):
    """Sec. 4.5.1: a multi-object scene is the elementwise min of single-object renders."""
    cam = camera.downsampled(4)
    meshes = [trimesh.load(demo_paths[n]) for n in ("box", "can", "mug")]
    poses = [random_poses(1, np.random.default_rng(s), z=(0.6, 0.8), xy=0.05)[0] for s in range(3)]
    singles = [R.render_full(R.build_meshlets(m.vertices, m.faces, False), P[None], cam)[0] for m, P in zip(meshes, poses)]
    composed = np.min([np.where(d > 0, d, np.inf) for d in singles], axis=0)
    union = trimesh.util.concatenate([m.copy().apply_transform(P) for m, P in zip(meshes, poses)])
    ref = embree_depth(union, np.eye(4), cam)
    composed = np.where(np.isfinite(composed), composed, 0)
    n, k = agreement(composed, ref)
    assert k / n >= 0.995


def test_nothing_in_view_and_behind_the_camera(demo_paths, camera):
    mesh = trimesh.load(demo_paths["can"])
    ml = R.build_meshlets(mesh.vertices, mesh.faces, closed=True)
    P = np.tile(np.eye(4), (2, 1, 1))
    P[0, :3, 3] = [0, 0, -1.0]  # behind the camera
    P[1, :3, 3] = [5.0, 0, 1.0]  # far off to the side
    out = R.render_full(ml, P, camera.downsampled(4))
    assert out.shape == (2, 120, 160) and not out.any()


def test_batch_sizes_share_compiled_programs(demo_paths, camera):
    """A stream of different batch sizes reuses bucketed programs instead of compiling each."""
    mesh = trimesh.load(demo_paths["can"])
    ml = R.build_meshlets(mesh.vertices, mesh.faces, closed=True)
    cam = camera.downsampled(4)
    rng = np.random.default_rng(0)
    R.render_full(ml, random_poses(40, rng, z=(0.7, 0.9), xy=0.05), cam)
    pre = R.prepass._cache_size()
    ras = R.raster_items._cache_size()
    for n in (33, 41, 50, 64, 35, 60):
        R.render_full(ml, random_poses(n, rng, z=(0.7, 0.9), xy=0.05), cam)
    assert R.prepass._cache_size() == pre  # all these sizes pad to the 64 bucket
    assert R.raster_items._cache_size() <= ras + 2 * len(R.KERNELS)


def test_open_closed_and_small_meshes_share_compiled_programs(demo_paths, camera):
    """Whether a mesh is closed is a value, not a compile-time flag, and meshes of up to
    MESHLET_FLOOR meshlets share one padded shape: after the can's renders, the box's and an
    open mesh's compile no new prepass or raster program."""
    import jax.numpy as jnp

    can = trimesh.load(demo_paths["can"])
    box = trimesh.load(demo_paths["small_box"])
    ml = R.build_meshlets(can.vertices, can.faces, closed=True)
    mb = R.build_meshlets(box.vertices, box.faces, closed=True)
    assert ml.tris.shape == mb.tris.shape == (R.MESHLET_FLOOR, 9, ml.size)
    cam = camera.downsampled(4)
    P = random_poses(40, np.random.default_rng(2), z=(0.7, 0.9), xy=0.05)
    R.render_full(ml, P, cam)
    pre, ras = R.prepass._cache_size(), R.raster_items._cache_size()
    R.render_full(mb, P, cam)
    R.render_full(R.Meshlets(ml.tris, False, ml.corners, ml.n_faces), P, cam)
    assert R.prepass._cache_size() == pre
    # the same work list drawn as a closed and as an open mesh: one raster program
    tris, intr, size = jnp.asarray(ml.tris), jnp.asarray(R.intrinsics_array(cam)), (cam.width, cam.height)
    Pd = jnp.asarray(np.concatenate([P, np.repeat(P[:1], R.batch_bucket(len(P)) - len(P), 0)]).astype(np.float32))
    cls, bbox = R.prepass(tris, Pd, intr, size=size, closed=True)
    roi, origins, _ = R.roi_for(np.asarray(bbox), size)
    closed = np.asarray(R.rasterize(tris, True, Pd, intr, size, roi, origins, np.asarray(cls)))
    ras = R.raster_items._cache_size()
    opened = np.asarray(R.rasterize(tris, False, Pd, intr, size, roi, origins, np.asarray(cls)))
    assert R.raster_items._cache_size() == ras
    # drawn open, the back faces of the drawn meshlets lie behind their front faces
    assert np.array_equal(np.isfinite(closed), np.isfinite(opened))
    assert np.abs(closed[np.isfinite(closed)] - opened[np.isfinite(opened)]).max() <= 1e-3


def test_batches_larger_than_a_chunk_are_split(demo_paths, camera):
    mesh = trimesh.load(demo_paths["small_box"])
    ml = R.build_meshlets(mesh.vertices, mesh.faces, closed=True)
    cam = camera.downsampled(8)
    rng = np.random.default_rng(1)
    P = random_poses(R.MAX_BATCH + 5, rng, z=(0.8, 1.0), xy=0.05)
    whole = R.render_full(ml, P, cam)
    parts = np.concatenate([R.render_full(ml, P[:7], cam), R.render_full(ml, P[7:], cam)])
    assert np.array_equal(whole, parts)


def test_single_poses_of_meshes_in_one_size_class_share_compiled_programs(camera):
    """``render_full`` of one pose: meshes of 160 and 200 meshlets (both padded to 256), near
    and far, left and right in the image, compile one prepass, one buffer and one read-back
    program between them (the ROI of a single pose is the whole image), and agree with Embree."""
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)  # 1,280 faces
    cyl = trimesh.creation.cylinder(radius=0.04, height=0.12, sections=400)  # 1,600 faces
    meshes = [(m, R.build_meshlets(m.vertices, m.faces, closed=True)) for m in (sphere, cyl)]
    assert [ml.tris.shape[0] for _, ml in meshes] == [160, 208] and {R.meshlet_bucket(ml.tris.shape[0]) for _, ml in meshes} == {256}
    cam = camera.downsampled(2)
    poses = list(random_poses(6, np.random.default_rng(4), z=(0.4, 1.0), xy=0.15))
    fns = (R.prepass, R.new_zbuffer, R.zbuffer_depth)
    for k, P in enumerate(poses):
        mesh, ml = meshes[k % 2]
        ours = R.render_full(ml, P[None], cam)[0]
        if k == 0:
            sizes = [f._cache_size() for f in fns]
        n, ok = agreement(ours, embree_depth(mesh, P, cam))
        assert n > 50 and ok / n >= 0.995, (k, ok, n)
    assert [f._cache_size() for f in fns] == sizes


def test_a_render_alone_fills_the_persistent_compilation_cache(tmp_path):
    """``render_full`` in a fresh process (as ``perch-jax synth`` and model loading use it,
    without a scorer) points JAX's compilation cache at ``$PERCH_JAX_CACHE/xla`` and writes its
    programs there (those that compile in over ``jax_persistent_cache_min_compile_time_secs``:
    at least the raster program), and a second process gives the same depth."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np, trimesh; from perch_jax.geometry import render as R; from perch_jax.geometry.camera import Camera\n"
        "m = trimesh.creation.box(extents=(0.1, 0.1, 0.1)); P = np.eye(4); P[2, 3] = 0.5\n"
        "d = R.render_full(R.build_meshlets(m.vertices, m.faces, True), P[None], Camera(80, 80, 32, 24, 64, 48))[0]\n"
        "import jax; print(int((d > 0).sum()), round(float(d.sum()), 3), jax.config.jax_compilation_cache_dir)"
    )
    env = dict(os.environ, PERCH_JAX_CACHE=str(tmp_path), PERCH_JAX_XLA_CACHE="1")
    out = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout for _ in range(2)]
    assert out[0].split()[2] == str(tmp_path / "xla")
    assert any(p.name.startswith("jit_raster_items") for p in (tmp_path / "xla").iterdir())
    assert out[0] == out[1] and int(out[0].split()[0]) > 100
