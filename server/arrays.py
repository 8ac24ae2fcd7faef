"""Arrays on the wire: base64 of raw little-endian bytes with dtype and shape, ``.npy`` bytes, or a
16-bit PNG depth image. JSON lists of numbers are not used for images or pose batches."""

from __future__ import annotations

import base64
import binascii
import io

import numpy as np
from perch_jax_client.wire import DTYPES, array_payload

from perch_jax.errors import InputError


def decode(payload, field: str, max_elements: int) -> np.ndarray:
    """An array from an ``ArrayPayload`` (``dtype``, ``shape``, ``data`` base64) or ``npy`` (base64 of
    a ``.npy`` file); InputError naming ``field`` when it does not decode or is too large."""
    try:
        raw = base64.b64decode(payload.data, validate=True)
    except (binascii.Error, ValueError):
        raise InputError(f"{field}.data", "is not valid base64") from None
    if payload.format == "npy":
        try:
            a = np.load(io.BytesIO(raw), allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise InputError(f"{field}.data", f"is not a .npy file: {e}") from None
        if a.size > max_elements:
            raise InputError(field, f"{a.size} elements exceed the limit of {max_elements}")
        return a
    if payload.dtype not in DTYPES:
        raise InputError(f"{field}.dtype", f"must be one of {sorted(DTYPES)}, got {payload.dtype!r}")
    shape = tuple(payload.shape or ())
    if any(s < 0 for s in shape):
        raise InputError(f"{field}.shape", f"must be non-negative, got {list(shape)}")
    n = int(np.prod(shape, dtype=np.int64)) if shape else 1
    if n > max_elements:
        raise InputError(field, f"{n} elements exceed the limit of {max_elements}")
    dt = np.dtype(DTYPES[payload.dtype])
    if len(raw) != n * dt.itemsize:
        raise InputError(f"{field}.data", f"holds {len(raw)} bytes; shape {list(shape)} of {payload.dtype} needs {n * dt.itemsize}")
    return np.frombuffer(raw, dt).reshape(shape)


def encode(a: np.ndarray) -> dict:
    """The wire form of an array (base64 raw bytes, dtype, shape)."""
    return {"format": "raw", **array_payload(a)}


def png_depth(data: str, depth_scale: float, field: str, max_pixels: int) -> np.ndarray:
    """(H, W) float32 metres from base64 of a 16-bit PNG whose values x ``depth_scale`` are
    millimetres (the BOP convention; 0: no depth), decoded as ``perch_jax`` reads a PNG file."""
    from perch_jax.scene.depthio import png_depth as decode_png

    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise InputError(field, "is not valid base64") from None
    return decode_png(io.BytesIO(raw), depth_scale, field, "depth_png", max_pixels)
