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


@pytest.mark.parametrize("factor", [2, 3, 4])
def test_downsample_is_the_block_median_of_the_valid_depths_without_warnings(camera, factor):
    """Against np.nanmedian per block (valid where at least half the block is): random depths with
    holes, whole blocks missing included, and no RuntimeWarning (a warnings filter around
    nanmedian was not safe under concurrent searches)."""
    import warnings

    rng = np.random.default_rng(factor)
    d = rng.uniform(0.4, 2.0, (480, 640))
    d[rng.random((480, 640)) < 0.3] = 0  # scattered holes
    d[100:160, 200:320] = 0  # a shadow: whole blocks missing
    obs = make_observation(d, camera)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        small, _ = downsample(obs, factor)
    h, w = 480 // factor, 640 // factor
    blocks = np.where(obs.valid, obs.depth, np.nan)[: h * factor, : w * factor].astype(np.float32)
    blocks = blocks.reshape(h, factor, w, factor).transpose(0, 2, 1, 3).reshape(h, w, -1)
    n = np.isfinite(blocks).sum(2)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = np.where(n * 2 >= factor * factor, np.nanmedian(blocks, axis=2), 0.0)
    assert (n == 0).any() and np.array_equal(small, np.nan_to_num(want).astype(np.float32))
