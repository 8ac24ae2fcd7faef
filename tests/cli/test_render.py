"""``perch-jax render``: the same depth as the renderer and Embree; bad arguments exit 2 naming the field."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from perch_jax.geometry.camera import Camera
from tests.conftest import YCBV_K


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "perch_jax.cli", *args], capture_output=True, text=True, timeout=300)


def test_cli_render_matches_the_renderer_and_embree(tmp_path, demo_paths):
    import trimesh

    from tests.conftest import embree_depth

    pose = np.eye(4)
    pose[:3, :3] = trimesh.transformations.rotation_matrix(0.7, [1, 1, 0])[:3, :3]
    pose[:3, 3] = [0.02, -0.01, 0.6]
    out = tmp_path / "d.npy"
    cam = Camera(*YCBV_K, 640, 480).downsampled(2)
    r = run_cli(
        "render", "--model", str(demo_paths["mug"]), "--units", "m", "--pose=" + ",".join(map(str, pose.reshape(-1))),
        f"--intrinsics={cam.fx},{cam.fy},{cam.cx},{cam.cy}", "--size", "320,240", "--out", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    d = np.load(out)
    assert d.dtype == np.float32 and d.shape == (240, 320)
    ref = embree_depth(trimesh.load(demo_paths["mug"]), pose, cam)
    hit = (d > 0) | (ref > 0)
    assert np.mean((np.abs(d - ref) < 1e-3)[hit]) > 0.995


@pytest.mark.parametrize(
    "args, message",
    [
        (["--pose=1,2,3", "--intrinsics=500,500,320,240", "--size", "640,480"], "pose: expected 16"),
        (["--pose=" + ",".join(["2"] * 16), "--intrinsics=500,500,320,240", "--size", "640,480"], "pose: must be a rigid"),
        (["--pose=1,0,0,0,0,1,0,0,0,0,1,1,0,0,0,1", "--intrinsics=500,500,320", "--size", "640,480"], "intrinsics: expected 4"),
        (["--pose=1,0,0,0,0,1,0,0,0,0,1,1,0,0,0,1", "--intrinsics=500,500,320,240", "--size", "640"], "size: expected 2"),
        (["--pose=1,0,0,0,0,1,0,0,0,0,1,1,0,0,0,1", "--intrinsics=500,500,3200,240", "--size", "640,480"], "intrinsics.cx"),
    ],
)
def test_cli_render_bad_arguments(tmp_path, demo_paths, args, message):
    r = run_cli("render", "--model", str(demo_paths["can"]), "--units", "m", "--out", str(tmp_path / "x.npy"), *args)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_cli_render_missing_model(tmp_path):
    r = run_cli(
        "render",
        "--model",
        str(tmp_path / "none.obj"),
        "--pose=1,0,0,0,0,1,0,0,0,0,1,1,0,0,0,1",
        "--intrinsics=500,500,320,240",
        "--size",
        "640,480",
        "--out",
        str(tmp_path / "x.npy"),
    )
    assert r.returncode == 2 and "model.path: no such file" in r.stderr
