"""Depth images on disk: 16-bit PNG with a depth scale (the BOP convention) and float32 .npy.

A BOP depth PNG stores ``value * depth_scale`` millimetres per pixel (YCB-V uses 0.1, so a value of
8000 is 0.8 m); a .npy holds float32 metres. Zero, NaN and infinite pixels are missing data.
"""

from __future__ import annotations

import pathlib

import numpy as np

from perch_jax.errors import InputError

MIN_SCALE, MAX_SCALE = 1e-4, 100.0  # mm per PNG unit


def read_depth(path, depth_scale: float | None = None, field: str = "depth") -> np.ndarray:
    """(H, W) float32 depth in metres (0 = missing) from a .png (16-bit, needs ``depth_scale``) or .npy."""
    p = pathlib.Path(path)
    if not p.exists():
        raise InputError(field, f"no such file: {p}")
    suffix = p.suffix.lower()
    if suffix == ".npy":
        try:
            d = np.load(p, allow_pickle=False)
        except (ValueError, OSError) as e:
            raise InputError(field, f"cannot read {p.name}: {e}") from None
        if d.ndim != 2 or not np.issubdtype(d.dtype, np.floating):
            raise InputError(field, f"{p.name} must hold a 2-D float array of metres, got {d.dtype} {d.shape}")
        d = d.astype(np.float32)
    elif suffix == ".png":
        if depth_scale is None:
            raise InputError(
                "depth_scale", f"{p.name} is a PNG: give its depth scale (millimetres per unit; BOP's scene_camera.json has it)"
            )
        with open(p, "rb") as f:
            return png_depth(f, depth_scale, field, p.name)
    else:
        raise InputError(field, f"unsupported depth file {p.suffix!r}: use a 16-bit .png or a float32 .npy in metres")
    d = np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float32)
    return d


def png_depth(file, depth_scale: float, field: str = "depth", name: str = "the image", max_pixels: int | None = None) -> np.ndarray:
    """(H, W) float32 metres (0 = missing) from a 16-bit single-channel PNG (a file object) whose
    values x ``depth_scale`` are millimetres (the BOP convention)."""
    from PIL import Image

    check_depth_scale(depth_scale)
    bad = (OSError, ValueError, Image.DecompressionBombError)  # PIL: UnidentifiedImageError is an OSError
    try:
        img = Image.open(file)  # reads the header only
    except bad as e:
        raise InputError(field, f"cannot read {name}: {e}") from None
    if max_pixels is not None and img.width * img.height > max_pixels:
        raise InputError(field, f"{img.width}x{img.height} exceeds the limit of {max_pixels} pixels")
    try:
        img.load()
    except bad as e:
        raise InputError(field, f"cannot read {name}: {e}") from None
    a = np.asarray(img)
    if a.ndim != 2 or a.dtype not in (np.uint16, np.int32, np.uint32, np.int16) and img.mode not in ("I;16", "I"):
        raise InputError(field, f"{name} is not a 16-bit single-channel depth PNG (mode {img.mode}, shape {a.shape})")
    d = a.astype(np.float32) * np.float32(depth_scale / 1000.0)
    return np.where(np.isfinite(d) & (d > 0), d, 0).astype(np.float32)


def check_depth_scale(depth_scale, field: str = "depth_scale") -> float:
    try:
        s = float(depth_scale)
    except (TypeError, ValueError):
        raise InputError(field, f"must be a number (millimetres per PNG unit), got {depth_scale!r}") from None
    if not np.isfinite(s) or not MIN_SCALE <= s <= MAX_SCALE:
        raise InputError(field, f"{s!r} millimetres per unit makes no sense; BOP datasets use 0.1 to 1")
    return s


def write_depth_png(path, depth_m: np.ndarray, depth_scale: float = 0.1) -> None:
    """Write metres as a 16-bit PNG of ``depth / depth_scale`` millimetre units (0 = missing)."""
    from PIL import Image

    check_depth_scale(depth_scale)
    d = np.asarray(depth_m, np.float64)
    v = np.where(np.isfinite(d) & (d > 0), np.round(d * 1000.0 / depth_scale), 0)
    if v.max(initial=0) > 65535:
        raise InputError("depth_scale", f"depth up to {d.max():.3g} m does not fit 16 bits at {depth_scale} mm per unit")
    Image.fromarray(v.astype(np.uint16)).save(path)
