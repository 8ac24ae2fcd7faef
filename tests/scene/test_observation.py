"""Observations: bad depth is refused naming the field; NaN and inf are missing data."""

from __future__ import annotations

import numpy as np
import pytest

from perch_jax.errors import InputError
from perch_jax.scene.observation import downsample, make_observation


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
