"""Depth files: PNG with a depth scale, .npy, missing values and errors."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from perch_jax.errors import InputError
from perch_jax.scene.depthio import read_depth, write_depth_png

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
