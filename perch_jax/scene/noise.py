"""Depth sensor noise for synthetic frames: what a Kinect or a RealSense does to a perfect depth map.

Five effects, in this order:

1. flying pixels: at depth edges a pixel may take a depth between the surfaces on either side
   (active stereo matches a window that straddles the edge);
2. axial noise, Gaussian with a standard deviation that grows with z^2;
3. quantisation: depth comes from integer disparity, so representable depths are spaced ~z^2 apart;
4. stereo shadows (``baseline`` > 0): background beside the left edge of a nearer surface is seen
   by one imager only and has no depth, over a band as wide as the disparity difference
   f b (1/z_near - 1/z_far) pixels;
5. dropouts: pixels at depth edges go missing with high probability, plus a small rate of random
   dropouts everywhere.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """Noise parameters (metres).

    axial: sigma(z) = a0 + a2 * (z - 0.4)^2; quant: depth step = q * z^2 (0: none);
    edge_drop: probability of dropping a pixel next to a depth jump of more than edge_jump;
    edge_width: how many pixels from the jump are affected; random_drop: dropout rate elsewhere;
    flying: probability that an edge pixel not dropped takes a depth drawn uniformly between the
    nearest and farthest depth of its 3x3 neighbourhood; baseline: stereo baseline (m) casting
    shadows (0: none).
    """

    a0: float = 0.0012
    a2: float = 0.0019
    quant: float = 0.0029
    edge_jump: float = 0.02
    edge_drop: float = 0.6
    edge_width: int = 2
    random_drop: float = 0.005
    flying: float = 0.0
    baseline: float = 0.0


SENSORS = {
    # Kinect v1 (structured light): Nguyen, Izadi, Lovell 2012; 2.9 mm steps at 1 m.
    "kinect": SensorModel(),
    # RealSense D435 (active stereo, 50 mm baseline): ~2% of z RMS at 2 m, finer quantisation,
    # more edge dropout, flying pixels at edges, shadows beside the left edges of near surfaces.
    "realsense": SensorModel(
        a0=0.0008, a2=0.0040, quant=0.0016, edge_jump=0.015, edge_drop=0.5, edge_width=2, random_drop=0.01, flying=0.5, baseline=0.05
    ),
    "none": SensorModel(a0=0.0, a2=0.0, quant=0.0, edge_drop=0.0, random_drop=0.0),
}


def _shadows(depth: np.ndarray, fb: float, max_px: int = 40) -> np.ndarray:
    """(H, W) bool pixels one stereo imager cannot see: a pixel at depth z is shadowed when a nearer
    pixel k columns to its right (k = 1..max_px) has a disparity larger by at least k,
    fb (1/z_near - 1/z) >= k (fb: focal length in pixels x baseline in m)."""
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-6), 0.0)
    out = np.zeros(depth.shape, bool)
    for k in range(1, max_px + 1):
        out[:, :-k] |= (depth[:, :-k] > 0) & (inv[:, k:] > 0) & (fb * (inv[:, k:] - inv[:, :-k]) >= k)
    return out


def depth_bias(shape: tuple[int, int], depth: np.ndarray, bias_mm: float, rng: np.random.Generator, cells: int = 4) -> np.ndarray:
    """(H, W) metres to add to ``depth``: a systematic error that puts surfaces behind where they
    are, as the real frames show (LM-O's depth 3-6 mm behind the annotated surfaces at ~1 m):
    z^2 x bias x (0.5 + 0.5 s), s in [0, 1] a smooth random field (a ``cells`` x ``cells`` grid,
    interpolated), so between half and all of ``bias_mm`` at 1 m, growing with z^2 like the noise."""
    coarse = rng.random((cells, cells))
    s = ndimage.zoom(coarse, (shape[0] / cells, shape[1] / cells), order=1, mode="nearest")[: shape[0], : shape[1]]
    return np.asarray(depth, np.float64) ** 2 * (bias_mm / 1000.0) * (0.5 + 0.5 * np.clip(s, 0, 1))


def apply_noise(
    depth: np.ndarray, sensor: SensorModel | str, rng: np.random.Generator, fx: float | None = None, bias_mm: float = 0.0
) -> np.ndarray:
    """(H, W) metres (0 = missing) -> a noisy copy, float32. ``fx`` (pixels) sizes stereo shadows;
    ``bias_mm`` > 0 adds :func:`depth_bias` (before the other effects)."""
    s = SENSORS[sensor] if isinstance(sensor, str) else sensor
    d = np.asarray(depth, np.float64).copy()
    valid = d > 0
    if bias_mm:
        d = np.where(valid, d + depth_bias(d.shape, d, bias_mm, rng), 0)
    jump = np.zeros(d.shape, bool)
    if s.edge_drop or s.flying:
        pad = np.pad(np.where(valid, depth, np.inf), 1, mode="edge")
        for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            nb = pad[1 + dy : 1 + dy + d.shape[0], 1 + dx : 1 + dx + d.shape[1]]
            jump |= np.abs(np.where(np.isfinite(nb), nb, 0) - depth) > s.edge_jump
        jump &= valid
    if s.flying:
        lo = ndimage.minimum_filter(np.where(valid, depth, np.inf), 3)
        hi = ndimage.maximum_filter(np.where(valid, depth, 0.0), 3)
        fly = jump & (rng.random(d.shape) < s.flying)
        d = np.where(fly, lo + rng.random(d.shape) * (hi - lo), d)
    if s.a0 or s.a2:
        sigma = s.a0 + s.a2 * (d - 0.4) ** 2
        d = np.where(valid, d + rng.normal(0, 1, d.shape) * sigma, 0)
    if s.quant:
        step = s.quant * np.maximum(d, 1e-3) ** 2
        d = np.where(valid, np.round(d / step) * step, 0)
    drop = np.zeros(d.shape, bool)
    if s.baseline and fx:
        drop |= _shadows(np.asarray(depth, np.float64), fx * s.baseline)
    if s.edge_drop:
        near = ndimage.binary_dilation(jump, iterations=max(s.edge_width - 1, 0)) if s.edge_width > 1 else jump
        drop |= near & (rng.random(d.shape) < s.edge_drop)
    if s.random_drop:
        drop |= rng.random(d.shape) < s.random_drop
    d[drop | ~valid | (d <= 0)] = 0
    return d.astype(np.float32)
