"""Shared fixtures: the YCB-V meshes (skipped cleanly when ../shared is absent) and demo objects."""

from __future__ import annotations

import os
import pathlib

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
YCBV = pathlib.Path(os.environ.get("PERCH_JAX_YCBV", ROOT.parent / "shared" / "ycbv" / "models"))
YCBV_K = (1066.778, 1067.487, 312.9869, 241.3109)


def ycbv_paths() -> list[pathlib.Path]:
    return sorted(YCBV.glob("*.ply")) if YCBV.is_dir() else []


@pytest.fixture(scope="session")
def ycbv_dir():
    if not ycbv_paths():
        pytest.skip(f"YCB-V meshes not found at {YCBV}")
    return YCBV


@pytest.fixture(scope="session")
def demo_paths(tmp_path_factory):
    from perch_jax.geometry.shapes import write_demo_objects

    return write_demo_objects(tmp_path_factory.mktemp("demo-objects"))


@pytest.fixture(scope="session")
def demo_models(demo_paths):
    from perch_jax.geometry.models import load_model
    from perch_jax.geometry.shapes import demo_symmetry

    return {n: load_model(p, units="m", symmetry=demo_symmetry(n)) for n, p in demo_paths.items()}


@pytest.fixture(scope="session")
def camera():
    from perch_jax.geometry.camera import Camera

    return Camera(*YCBV_K, 640, 480)


def random_poses(n: int, rng, z=(0.5, 1.0), xy=0.12) -> np.ndarray:
    """(n, 4, 4) camera-from-model poses: random rotations in front of the camera."""
    from scipy.spatial.transform import Rotation

    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = Rotation.random(n, random_state=int(rng.integers(1 << 31))).as_matrix()
    P[:, :3, 3] = np.stack([rng.uniform(-xy, xy, n), rng.uniform(-xy * 0.75, xy * 0.75, n), rng.uniform(*z, n)], 1)
    return P


def embree_depth(mesh, pose: np.ndarray, cam) -> np.ndarray:
    """Reference first-hit depth by an Embree ray cast (trimesh + embreex) of every pixel centre."""
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    rays = cam.rays().reshape(-1, 3)
    Rinv = pose[:3, :3].T
    origin = -Rinv @ pose[:3, 3]
    dirs = rays @ Rinv.T
    loc, idx, _ = RayMeshIntersector(mesh).intersects_location(np.tile(origin, (len(dirs), 1)), dirs, multiple_hits=False)
    out = np.zeros(len(dirs))
    out[idx] = (loc @ pose[:3, :3].T + pose[:3, 3])[:, 2]
    return out.reshape(cam.height, cam.width)


def plane_error(table, T_ct):
    """(angle in degrees, offset at the true origin, offset error) of an estimated table against the true camera-from-table."""
    import math

    n_true = T_ct[:3, :3] @ np.array([0, 0, 1.0])
    d_true = -float(n_true @ T_ct[:3, 3])
    ang = math.degrees(math.acos(np.clip(table.normal @ n_true, -1, 1)))
    # offset error: distance along the normal at the true origin
    return ang, abs(table.normal @ T_ct[:3, 3] + table.offset), abs(table.offset - d_true)
