"""Pinhole camera: intrinsics, image size, scoring resolution and pixel rays.

Conventions (those of OpenCV and BOP): the camera looks down +z, x right, y down; pixel ``(row i,
column j)`` has its centre at image coordinates ``(u, v) = (j, i)``; a point ``(x, y, z)`` projects
to ``u = fx x / z + cx``, ``v = fy y / z + cy``. Depth is the z coordinate in metres, not the
distance along the ray.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from perch_jax.errors import InputError

MAX_IMAGE_SIDE = 8192


@dataclasses.dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics and the image size they belong to."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        validate_camera(self)

    @classmethod
    def from_K(cls, K, width: int, height: int) -> Camera:
        """From a 3x3 matrix (or its 9 row-major numbers) such as BOP's ``cam_K``."""
        k = np.asarray(K, dtype=np.float64).reshape(-1)
        if k.size != 9:
            raise InputError("intrinsics.K", f"expected 9 numbers (a 3x3 matrix), got {k.size}")
        return cls(float(k[0]), float(k[4]), float(k[2]), float(k[5]), int(width), int(height))

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return self.width, self.height

    def downsampled(self, factor: int) -> Camera:
        """The camera of an image downsampled by an integer ``factor`` (blocks of factor x factor).

        Pixel centres map exactly: scoring pixel ``j`` is the centre of full-resolution pixels
        ``factor*j .. factor*j + factor - 1``.
        """
        factor = int(factor)
        if factor < 1:
            raise InputError("scoring.downsample", f"must be a positive integer, got {factor}")
        if self.width // factor < 8 or self.height // factor < 8:
            raise InputError(
                "scoring.downsample",
                f"factor {factor} leaves a {self.width // factor}x{self.height // factor} image; the scoring image must be at least 8x8",
            )
        return Camera(
            self.fx / factor,
            self.fy / factor,
            (self.cx + 0.5) / factor - 0.5,
            (self.cy + 0.5) / factor - 0.5,
            self.width // factor,
            self.height // factor,
        )

    def max_tan(self) -> tuple[float, float]:
        """Largest |x/z| and |y/z| of any pixel-centre ray (the half field of view's tangents)."""
        tu = max(abs(0 - self.cx), abs(self.width - 1 - self.cx)) / self.fx
        tv = max(abs(0 - self.cy), abs(self.height - 1 - self.cy)) / self.fy
        return tu, tv

    def rays(self) -> np.ndarray:
        """(H, W, 3) float64 ray directions with unit z through every pixel centre."""
        j, i = np.meshgrid(np.arange(self.width), np.arange(self.height))
        return np.stack([(j - self.cx) / self.fx, (i - self.cy) / self.fy, np.ones_like(j, float)], -1)

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) depth in metres -> (H, W, 3) camera-frame points (0 depth gives the origin)."""
        return self.rays() * np.asarray(depth, dtype=np.float64)[..., None]

    def project(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> (..., 2) image coordinates (u, v)."""
        p = np.asarray(points, dtype=np.float64)
        return np.stack([self.fx * p[..., 0] / p[..., 2] + self.cx, self.fy * p[..., 1] / p[..., 2] + self.cy], -1)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def validate_camera(cam: Camera, field: str = "intrinsics") -> None:
    """Raise InputError naming the field if the intrinsics cannot describe a real camera."""
    for name in ("fx", "fy", "cx", "cy"):
        v = getattr(cam, name)
        if not isinstance(v, (int, float, np.floating, np.integer)) or not math.isfinite(float(v)):
            raise InputError(f"{field}.{name}", f"must be a finite number, got {v!r}")
    for name in ("width", "height"):
        v = getattr(cam, name)
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool):
            raise InputError(f"{field}.{name}", f"must be an integer number of pixels, got {v!r}")
        if not 1 <= v <= MAX_IMAGE_SIDE:
            raise InputError(f"{field}.{name}", f"must be between 1 and {MAX_IMAGE_SIDE} pixels, got {v}")
    if cam.fx <= 0 or cam.fy <= 0:
        raise InputError(f"{field}.fx", f"focal lengths must be positive, got fx={cam.fx}, fy={cam.fy}")
    if not 0.5 <= cam.fx / cam.fy <= 2.0:
        raise InputError(f"{field}.fy", f"fx/fy = {cam.fx / cam.fy:.3g}; pixels that far from square are not a pinhole camera")
    # A field of view over 170 degrees is not a pinhole camera (fx < W / (2 tan 85deg)).
    if cam.fx < cam.width / (2 * math.tan(math.radians(85))) or cam.fy < cam.height / (2 * math.tan(math.radians(85))):
        raise InputError(
            f"{field}.fx",
            f"focal length {cam.fx:g} px gives a field of view over 170 degrees for a {cam.width} px wide image; are the intrinsics for another image size?",
        )
    if not (-0.5 <= cam.cx <= cam.width - 0.5) or not (-0.5 <= cam.cy <= cam.height - 0.5):
        raise InputError(
            f"{field}.cx",
            f"principal point ({cam.cx:g}, {cam.cy:g}) lies outside the {cam.width}x{cam.height} image; "
            "are the intrinsics for another image size?",
        )
