"""Sensor noise (stereo shadows, flying pixels) and the flying-pixel filter, against hand-made frames."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from perch_jax.scene.noise import SensorModel, apply_noise
from perch_jax.scene.preprocess import flying_pixels

FX = 615.0
OFF = dict(a0=0.0, a2=0.0, quant=0.0, edge_drop=0.0, random_drop=0.0)


def plate_frame(z_near=0.6, z_far=1.0):
    """A wall at z_far and a plate at z_near over rows 200-279, columns 300-339: (depth, plate mask)."""
    d = np.full((480, 640), z_far)
    plate = np.zeros(d.shape, bool)
    plate[200:280, 300:340] = True
    d[plate] = z_near
    return d, plate


def test_stereo_shadow_is_as_wide_as_the_disparity_step():
    """Beside the plate's left edge the wall is seen by one imager only: no depth over
    f b (1/z_near - 1/z_far) = 615 x 0.05 x (1/0.6 - 1) = 20.5 pixels, i.e. columns 280-299."""
    d, plate = plate_frame()
    out = apply_noise(d, SensorModel(**OFF, baseline=0.05), np.random.default_rng(0), fx=FX)
    missing = out == 0
    expect = np.zeros(d.shape, bool)
    expect[200:280, 280:300] = True
    assert (missing == expect).all()
    # no baseline, or no focal length given: no shadow
    assert (apply_noise(d, SensorModel(**OFF), np.random.default_rng(0), fx=FX) > 0).all()


def test_flying_pixels_fall_between_the_surfaces_and_the_filter_removes_them():
    d, plate = plate_frame()
    rng = np.random.default_rng(1)
    noisy = apply_noise(d, SensorModel(**OFF, flying=1.0), rng, fx=FX)
    edge = (ndimage.binary_dilation(plate) & ~plate) | (plate & ~ndimage.binary_erosion(plate))
    moved = np.abs(noisy - d) > 1e-6
    assert moved.any() and not (moved & ~edge).any()  # only edge pixels fly ...
    assert ((noisy[moved] >= 0.6 - 1e-6) & (noisy[moved] <= 1.0 + 1e-6)).all()  # ... to depths between the surfaces
    # those more than 1 cm from both surfaces lie on no surface: the filter finds nearly all of them
    off = moved & (np.abs(noisy - 0.6) > 0.01) & (np.abs(noisy - 1.0) > 0.01)
    flagged = flying_pixels(noisy, FX)
    assert off.sum() > 50 and (flagged & off).sum() >= 0.9 * off.sum()
    assert not (flagged & ~edge).any()  # and nothing away from the edges
    # with the full RealSense model (noise growing with z^2, quantisation, dropouts) the surfaces
    # away from the edges keep all but a fraction of a percent of their pixels
    noisy = apply_noise(d, "realsense", np.random.default_rng(2), fx=FX)
    inner = ~ndimage.binary_dilation(edge, iterations=3) & (noisy > 0)
    assert (flying_pixels(noisy, FX) & inner).sum() < 0.005 * inner.sum()


def test_a_one_pixel_wide_line_is_a_surface():
    """A thin structure (a handle seen edge-on) is one pixel wide: its neighbours along it support it."""
    d = np.full((100, 100), 1.0)
    d[20:80, 50] = 0.7
    assert not flying_pixels(d, FX)[21:79, 50].any()


def test_depth_bias_puts_surfaces_behind_by_half_to_all_of_it_growing_with_z_squared():
    """``--depth-bias 6``: surfaces 3-6 mm behind at 1 m (LM-O's measured depth against its
    annotation), 12-24 mm at 2 m; smooth (no step between neighbours above 0.1 mm), missing stays missing."""
    d, _ = plate_frame(z_near=1.0, z_far=2.0)
    d[:10] = 0
    out = apply_noise(d, SensorModel(**OFF), np.random.default_rng(3), bias_mm=6.0).astype(np.float64)
    extra = (out - d)[d > 0] / d[d > 0] ** 2
    assert extra.min() >= 0.003 - 1e-6 and extra.max() <= 0.006 + 1e-6 and extra.max() - extra.min() > 0.001
    assert (out[:10] == 0).all()
    smooth = np.where(d > 0, out - d, np.nan) / np.where(d > 0, d**2, np.nan)
    assert np.nanmax(np.abs(np.diff(smooth[10:], axis=1))) < 1e-4
