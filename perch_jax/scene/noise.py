"""Depth sensor noise for synthetic frames: what a Kinect or a RealSense does to a perfect depth map.

Three effects, in this order:

1. axial noise, Gaussian with a standard deviation that grows with z^2;
2. quantisation: depth comes from integer disparity, so representable depths are spaced ~z^2 apart;
3. dropouts: pixels at depth edges (occlusion shadows of the projector, flying pixels) go missing
   with high probability, plus a small rate of random dropouts everywhere.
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
    edge_width: how many pixels from the jump are affected; random_drop: dropout rate elsewhere.
    """

    a0: float = 0.0012
    a2: float = 0.0019
    quant: float = 0.0029
    edge_jump: float = 0.02
    edge_drop: float = 0.6
    edge_width: int = 2
    random_drop: float = 0.005


SENSORS = {
    # Kinect v1 (structured light): Nguyen, Izadi, Lovell 2012; 2.9 mm steps at 1 m.
    "kinect": SensorModel(),
    # RealSense D435 at 640x480: ~2% of z RMS at 2 m, finer quantisation, more edge dropout.
    "realsense": SensorModel(a0=0.0008, a2=0.0040, quant=0.0016, edge_jump=0.015, edge_drop=0.7, edge_width=2, random_drop=0.01),
    "none": SensorModel(a0=0.0, a2=0.0, quant=0.0, edge_drop=0.0, random_drop=0.0),
}


def apply_noise(depth: np.ndarray, sensor: SensorModel | str, rng: np.random.Generator) -> np.ndarray:
    """(H, W) metres (0 = missing) -> a noisy copy, float32."""
    s = SENSORS[sensor] if isinstance(sensor, str) else sensor
    d = np.asarray(depth, np.float64).copy()
    valid = d > 0
    if s.a0 or s.a2:
        sigma = s.a0 + s.a2 * (d - 0.4) ** 2
        d = np.where(valid, d + rng.normal(0, 1, d.shape) * sigma, 0)
    if s.quant:
        step = s.quant * np.maximum(d, 1e-3) ** 2
        d = np.where(valid, np.round(d / step) * step, 0)
    drop = np.zeros(d.shape, bool)
    if s.edge_drop:
        pad = np.pad(np.where(valid, depth, np.inf), 1, mode="edge")
        jump = np.zeros(d.shape, bool)
        for dy, dx in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            nb = pad[1 + dy : 1 + dy + d.shape[0], 1 + dx : 1 + dx + d.shape[1]]
            jump |= np.abs(np.where(np.isfinite(nb), nb, 0) - depth) > s.edge_jump
        near = ndimage.binary_dilation(jump & valid, iterations=max(s.edge_width - 1, 0)) if s.edge_width > 1 else jump
        drop |= near & (rng.random(d.shape) < s.edge_drop)
    if s.random_drop:
        drop |= rng.random(d.shape) < s.random_drop
    d[drop | ~valid | (d <= 0)] = 0
    return d.astype(np.float32)
