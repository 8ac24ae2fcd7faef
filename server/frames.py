"""A request's frame (server.schemas.Frame) as the library's inputs: an Observation and its hints."""

from __future__ import annotations

import numpy as np

from perch_jax.errors import InputError
from perch_jax.geometry.camera import Camera, validate_camera
from perch_jax.scene.depthio import check_depth_scale
from perch_jax.scene.observation import make_observation
from perch_jax.scene.table import check_rigid
from server import arrays
from server.schemas import Frame


def from_request(frame: Frame, max_pixels: int) -> dict:
    """dict(observation, up, camera_from_table) of a Frame, or InputError naming the field."""
    k = frame.intrinsics
    if k.width * k.height > max_pixels:
        raise InputError("frame.intrinsics.width", f"{k.width}x{k.height} exceeds the limit of {max_pixels} pixels")
    try:
        cam = Camera(k.fx, k.fy, k.cx, k.cy, k.width, k.height)
    except InputError as e:  # the library names "intrinsics...": here it is the frame's
        raise InputError(f"frame.{e.field}", e.message) from None
    validate_camera(cam, "frame.intrinsics")
    if (frame.depth_png is None) == (frame.depth is None):
        raise InputError("frame.depth", "give exactly one of depth_png (16-bit PNG, base64) and depth (an array of metres)")
    if frame.depth_png is not None:
        scale = check_depth_scale(frame.depth_scale, "frame.depth_scale")
        depth = arrays.png_depth(frame.depth_png, scale, "frame.depth_png", max_pixels)
        field = "frame.depth_png"
    else:
        depth = arrays.decode(frame.depth, "frame.depth", max_pixels)
        if depth.dtype.kind != "f":
            raise InputError("frame.depth.dtype", f"must be float32 or float64 metres, got {depth.dtype}")
        field = "frame.depth"
    mask = None
    if frame.mask is not None:
        mask = arrays.decode(frame.mask, "frame.mask", max_pixels)
    obs = make_observation(depth, cam, mask, field=field)
    T = None if frame.camera_from_table is None else check_rigid(np.asarray(frame.camera_from_table, float), "frame.camera_from_table")
    if frame.up is not None and T is not None:
        raise InputError("frame.up", "give up or camera_from_table, not both")
    return {"observation": obs, "up": frame.up, "camera_from_table": T}
