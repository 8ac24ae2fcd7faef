"""Bad input gets a clear error naming the field: cameras, depth images, scorer requests, CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from perch_jax.camera import Camera
from perch_jax.errors import InputError, NotFoundError
from perch_jax.observation import downsample, make_observation
from perch_jax.scorer import MAX_HYPOTHESES, Scorer, ScoreRequest
from tests.conftest import YCBV_K


@pytest.mark.parametrize(
    "args, field, message",
    [
        ((0, 500, 320, 240, 640, 480), "intrinsics.fx", "positive"),
        ((float("nan"), 500, 320, 240, 640, 480), "intrinsics.fx", "finite"),
        ((500, 500, 900, 240, 640, 480), "intrinsics.cx", "outside"),
        ((500, 500, 320, 240, 0, 480), "intrinsics.width", "between"),
        ((500, 500, 320, 240, 640.5, 480), "intrinsics.width", "integer"),
        ((500, 1500, 320, 240, 640, 480), "intrinsics.fy", "square"),
        ((10, 10, 320, 240, 640, 480), "intrinsics.fx", "170 degrees"),
    ],
)
def test_camera_errors(args, field, message):
    with pytest.raises(InputError) as e:
        Camera(*args)
    assert e.value.field == field and message in e.value.message


def test_depth_errors(camera):
    ok = np.full((480, 640), 0.8)
    with pytest.raises(InputError, match="640x480") as e:
        make_observation(np.ones((240, 320)), camera)
    assert e.value.field == "depth"
    with pytest.raises(InputError, match="no valid pixels"):
        make_observation(np.full((480, 640), np.nan), camera)
    with pytest.raises(InputError, match="no valid pixels"):
        make_observation(np.zeros((480, 640)), camera)
    with pytest.raises(InputError, match="millimetres"):
        make_observation(ok * 1000, camera)
    with pytest.raises(InputError, match="negative"):
        make_observation(-ok, camera)
    with pytest.raises(InputError, match="2-D"):
        make_observation(np.ones(10), camera)
    with pytest.raises(InputError) as e:
        make_observation(ok, camera, mask=np.ones((10, 10), bool))
    assert e.value.field == "mask"


def test_nan_and_inf_are_missing_data_never_points(camera):
    d = np.full((480, 640), 0.8)
    d[:10] = np.nan
    d[10:20] = np.inf
    d[20:30] = 0
    obs = make_observation(d, camera)
    assert not obs.valid[:30].any() and obs.valid[30:].all()
    small, cam = downsample(obs, 4)
    assert small.shape == (120, 160) and np.all(small[:7] == 0) and np.all(small[8:] == pytest.approx(0.8))
    assert cam.fx == pytest.approx(camera.fx / 4) and cam.cx == pytest.approx((camera.cx + 0.5) / 4 - 0.5)


@pytest.fixture(scope="module")
def scorer_scene(demo_models, camera):
    s = Scorer()
    s.add_model(demo_models["can"])
    d = np.zeros((480, 640))
    d[200:300, 250:350] = 0.8
    return s, s.add_scene(make_observation(d, camera))


def test_scorer_request_errors(scorer_scene):
    s, h = scorer_scene
    P = np.eye(4)[None].repeat(2, 0)
    P[:, 2, 3] = 0.8
    cases = [
        (ScoreRequest("scene-999", "can", P), NotFoundError, "scene"),
        (ScoreRequest(h, "teapot", P), NotFoundError, "model_id"),
        (ScoreRequest(h, "can", np.ones((2, 3, 3))), InputError, "poses"),
        (ScoreRequest(h, "can", P * 2), InputError, "poses"),
        (ScoreRequest(h, ["can"], P), InputError, "model_ids"),
        (ScoreRequest(h, "can", np.full((1, 4, 4), np.nan)), InputError, "poses"),
        (ScoreRequest(h, "can", P, parent=[("can", np.zeros(5))]), InputError, "pose"),
    ]
    for req, exc, field in cases:
        with pytest.raises(exc) as e:
            s.score(req)
        assert e.value.field == field, (req, e.value)


def test_oversized_request_is_refused_before_any_work(scorer_scene, monkeypatch):
    import perch_jax.scorer as S

    s, h = scorer_scene
    monkeypatch.setattr(S, "MAX_HYPOTHESES", 3)
    P = np.eye(4)[None].repeat(4, 0)
    with pytest.raises(InputError, match="more than the limit"):
        s.score(ScoreRequest(h, "can", P))
    assert MAX_HYPOTHESES >= 100_000


def test_scene_errors(scorer_scene, camera):
    s, _ = scorer_scene
    obs = make_observation(np.full((480, 640), 0.8), camera)
    with pytest.raises(InputError) as e:
        s.add_scene(obs, delta=5.0)
    assert e.value.field == "delta"
    with pytest.raises(InputError) as e:
        s.add_scene(obs, downsample_factor=100)
    assert e.value.field == "scoring.downsample"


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
