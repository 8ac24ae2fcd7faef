"""What the commands share: progress on stderr, parsing of number lists, and depth images as PNG."""

from __future__ import annotations

import sys

import numpy as np

from perch_jax.errors import InputError


def say(message: str) -> None:
    """Progress goes to stderr (stdout carries the command's result)."""
    print(message, file=sys.stderr, flush=True)


def parse_floats(text: str, n: int, field: str) -> list[float]:
    """``n`` finite comma-separated numbers, or InputError naming ``field``."""
    try:
        vals = [float(x) for x in text.replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise InputError(field, f"expected {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise InputError(field, f"expected {n} comma-separated numbers, got {len(vals)}")
    if not all(np.isfinite(vals)):
        raise InputError(field, "numbers must be finite")
    return vals


def parse_ids(text: str, field: str) -> list[int]:
    """Comma-separated integer ids (at least one), or InputError naming ``field``."""
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(field, f"expected comma-separated integers, got {text!r}") from None
    if not ids:
        raise InputError(field, "give at least one id")
    return ids


def depth_rgb(depth: np.ndarray, vmin=None, vmax=None) -> np.ndarray:
    """(H, W, 3) uint8 colour image of a depth map (turbo colormap; black = no depth)."""
    from matplotlib import colormaps

    d = np.asarray(depth, float)
    valid = np.isfinite(d) & (d > 0)
    lo = vmin if vmin is not None else (d[valid].min() if valid.any() else 0)
    hi = vmax if vmax is not None else (d[valid].max() if valid.any() else 1)
    x = np.clip((np.where(valid, d, lo) - lo) / max(hi - lo, 1e-9), 0, 1)
    rgb = (colormaps["turbo"](x)[..., :3] * 255).astype(np.uint8)
    rgb[~valid] = 0
    return rgb


def depth_png(depth: np.ndarray, path, vmin=None, vmax=None) -> None:
    """Write a depth image as a colour PNG (turbo colormap; black = no depth)."""
    from PIL import Image

    Image.fromarray(depth_rgb(depth, vmin, vmax)).save(path)


def side_by_side_png(left: np.ndarray, right: np.ndarray, path, gap: int = 4) -> None:
    """Two depth maps on one colour scale, side by side, with a ``gap``-pixel white gap."""
    from PIL import Image

    both = np.concatenate([left[np.isfinite(left) & (left > 0)], right[np.isfinite(right) & (right > 0)]])
    lo, hi = (both.min(), both.max()) if both.size else (0, 1)
    white = np.full((left.shape[0], gap, 3), 255, np.uint8)
    Image.fromarray(np.concatenate([depth_rgb(left, lo, hi), white, depth_rgb(right, lo, hi)], 1)).save(path)
