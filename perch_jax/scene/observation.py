"""The observed scene: a depth image, its camera, and its downsampled copy for scoring.

Zero, NaN and infinite depths are missing data, never points. The scoring image is the depth
downsampled by an integer factor: each scoring pixel takes the median of the valid depths in its
factor x factor block (a block with fewer than half valid pixels is missing), placed on the ray
through the block's centre. Poses are estimated against the scoring image but reported at full
precision; nothing is rounded to pixels.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from perch_jax.errors import InputError
from perch_jax.geometry.camera import Camera

MAX_DEPTH_M = 20.0  # depths beyond this are treated as missing (no depth camera measures them)
DEFAULT_SCORING_WIDTH = 160


@dataclasses.dataclass(frozen=True)
class Observation:
    """A validated depth observation.

    Attributes:
      depth: (H, W) float32 metres, 0 where missing.
      camera: the full-resolution camera.
      mask: optional (H, W) bool region of interest (False pixels are ignored).
    """

    depth: np.ndarray
    camera: Camera
    mask: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        v = self.depth > 0
        return v if self.mask is None else v & self.mask


def make_observation(depth, camera: Camera, mask=None, field: str = "depth") -> Observation:
    """Validate a depth array (metres) against a camera; missing data becomes 0."""
    if not isinstance(camera, Camera):
        raise InputError("intrinsics", "expected a Camera")
    try:
        d = np.array(depth, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(field, "must be a numeric 2-D array of depths in metres") from None
    if d.ndim == 3 and d.shape[2] == 1:
        d = d[..., 0]
    if d.ndim != 2:
        raise InputError(field, f"must be a 2-D image, got an array of shape {d.shape}")
    if d.shape != (camera.height, camera.width):
        raise InputError(
            field,
            f"image is {d.shape[1]}x{d.shape[0]} (WxH) but the intrinsics are for {camera.width}x{camera.height}",
        )
    finite = np.isfinite(d)
    if np.any(d[finite] < 0):
        raise InputError(field, "contains negative depths; depth must be in metres, >= 0 (0 = missing)")
    vals = d[finite & (d > 0)]
    if vals.size and np.median(vals) > 10.0:
        raise InputError(
            field, f"median depth is {np.median(vals):.4g} m; is the depth in millimetres? pass metres (or the PNG's depth scale)"
        )
    d[~finite | (d <= 0) | (d > MAX_DEPTH_M)] = 0.0
    if not np.any(d > 0):
        raise InputError(field, "has no valid pixels (all zero, NaN or infinite)")
    m = None
    if mask is not None:
        m = np.asarray(mask)
        if m.shape != d.shape:
            raise InputError("mask", f"mask is {m.shape[1]}x{m.shape[0]} but the depth is {d.shape[1]}x{d.shape[0]}")
        m = m.astype(bool)
        if not np.any(m & (d > 0)):
            raise InputError("mask", "selects no valid depth pixels")
    return Observation(d.astype(np.float32), camera, m)


def scoring_factor(camera: Camera, width: int | None = None, factor: int | None = None) -> int:
    """Integer downsampling factor for a requested scoring width (default 160 px) or factor."""
    if factor is not None:
        if not isinstance(factor, (int, np.integer)) or factor < 1:
            raise InputError("scoring.downsample", f"must be a positive integer, got {factor!r}")
        return int(factor)
    width = DEFAULT_SCORING_WIDTH if width is None else width
    if not isinstance(width, (int, np.integer)) or width < 8:
        raise InputError("scoring.width", f"must be an integer >= 8, got {width!r}")
    return max(1, int(round(camera.width / width)))


def downsample(obs: Observation, factor: int) -> tuple[np.ndarray, Camera]:
    """Block-median downsampling of the valid depths: ((h, w) float32 metres, scoring camera)."""
    cam = obs.camera.downsampled(factor)
    h, w = cam.height, cam.width
    d = obs.depth[: h * factor, : w * factor].astype(np.float32)
    valid = obs.valid[: h * factor, : w * factor]
    if factor == 1:
        return np.where(valid, d, 0).astype(np.float32), cam
    blocks = np.where(valid, d, np.nan).reshape(h, factor, w, factor).transpose(0, 2, 1, 3).reshape(h, w, -1)
    count = valid.reshape(h, factor, w, factor).sum((1, 3))
    # The median of each block's valid depths, from a sort that puts the NaNs last: what
    # np.nanmedian gives (the same arrays on the real frames at factors 2-8), without its warning
    # on all-NaN blocks, which a warnings filter cannot silence safely under concurrent searches.
    s = np.sort(blocks, axis=2)
    k = np.maximum(count, 1)[..., None]
    med = (np.take_along_axis(s, (k - 1) // 2, 2)[..., 0] + np.take_along_axis(s, k // 2, 2)[..., 0]) / 2
    # a block with no valid depth (its med NaN) has count 0 and gets 0: no nan_to_num needed
    return np.where(count * 2 >= factor * factor, med, 0.0).astype(np.float32), cam


def depth_range(depth: np.ndarray) -> tuple[float, float]:
    v = depth[depth > 0]
    return (float(v.min()), float(v.max())) if v.size else (math.nan, math.nan)
