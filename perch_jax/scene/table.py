"""The support plane: camera-from-table transforms and 3-DoF hypotheses on it.

The table frame has its origin on the support plane and +z along the plane's normal, up, away from
the table. A 3-DoF hypothesis is (model, resting pose k, x, y, yaw):

    table_from_model  = Trans(x, y, 0) @ Rz(yaw) @ model.resting.transforms[k]
    camera_from_model = camera_from_table @ table_from_model

so (x, y) is where the model's origin stands on the table and yaw turns it about the normal.
"""

from __future__ import annotations

import math

import numpy as np

from perch_jax.errors import InputError


def check_rigid(T, field: str) -> np.ndarray:
    """A (4, 4) rigid transform as float64, or InputError naming ``field``."""
    try:
        M = np.asarray(T, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(field, "must be a 4x4 matrix of numbers") from None
    if M.size == 16:
        M = M.reshape(4, 4)
    if M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise InputError(field, f"must be a finite 4x4 matrix, got shape {M.shape}")
    R = M[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) <= 0 or np.abs(M[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise InputError(field, "must be a rigid transform (orthonormal rotation with det +1, last row 0,0,0,1)")
    return M


def look_at_table(distance: float = 0.8, elevation_deg: float = 50.0, azimuth_deg: float = 0.0, target=(0.0, 0.0, 0.0)) -> np.ndarray:
    """camera-from-table for a camera at ``distance`` from ``target``, ``elevation`` above the plane.

    Azimuth 0 puts the camera on the table's -y side looking towards +y; the camera's x axis stays
    parallel to the table (no roll).
    """
    if not 0 < elevation_deg <= 90:
        raise InputError("elevation", f"must be in (0, 90] degrees, got {elevation_deg}")
    if distance <= 0:
        raise InputError("distance", f"must be positive, got {distance}")
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    tgt = np.asarray(target, float)
    eye = tgt + distance * np.array([math.sin(a) * math.cos(e), -math.cos(a) * math.cos(e), math.sin(e)])
    fwd = (tgt - eye) / distance
    if abs(fwd[2]) > 1 - 1e-9:  # looking straight down: pick x along the table's x
        right = np.array([math.cos(a), math.sin(a), 0.0])
    else:
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    T_tc = np.eye(4)
    T_tc[:3, :3] = np.stack([right, down, fwd], 1)
    T_tc[:3, 3] = eye
    return np.linalg.inv(T_tc)


def yaw_matrix(yaw) -> np.ndarray:
    """(..., 4, 4) rotations about the table normal."""
    yaw = np.asarray(yaw, float)
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.zeros(yaw.shape + (4, 4))
    T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1] = c, -s, s, c
    T[..., 2, 2] = T[..., 3, 3] = 1.0
    return T


def table_poses(resting_transforms: np.ndarray, rest, x, y, yaw) -> np.ndarray:
    """(N, 4, 4) table-from-model transforms of 3-DoF hypotheses (arrays broadcast to N)."""
    rest, x, y, yaw = np.broadcast_arrays(np.asarray(rest, int), np.asarray(x, float), np.asarray(y, float), np.asarray(yaw, float))
    T = yaw_matrix(yaw.reshape(-1)) @ np.asarray(resting_transforms)[rest.reshape(-1)]
    T[:, 0, 3] += x.reshape(-1)
    T[:, 1, 3] += y.reshape(-1)
    return T


def camera_poses(camera_from_table: np.ndarray, resting_transforms: np.ndarray, rest, x, y, yaw) -> np.ndarray:
    """(N, 4, 4) camera-from-model transforms of 3-DoF hypotheses."""
    return np.asarray(camera_from_table) @ table_poses(resting_transforms, rest, x, y, yaw)


def to_3dof(table_from_model: np.ndarray, resting_transforms: np.ndarray) -> tuple[int, float, float, float, float]:
    """Nearest 3-DoF description of a table-from-model pose.

    Returns (rest index, x, y, yaw, tilt): the resting pose whose up axis is closest, the model
    origin's table position, the yaw that best aligns that resting pose, and the remaining angle
    (radians) between the pose's up axis and the resting pose's (0 for a pose on the table).
    """
    T = np.asarray(table_from_model, float)
    up = T[:3, :3].T @ np.array([0, 0, 1.0])  # table up, in the model frame
    best = None
    for k, Rk in enumerate(np.asarray(resting_transforms)):
        up_k = Rk[:3, :3].T @ np.array([0, 0, 1.0])
        ang = math.acos(float(np.clip(up @ up_k, -1, 1)))
        if best is None or ang < best[1]:
            best = (k, ang)
    k, tilt = best
    Rk = np.asarray(resting_transforms)[k][:3, :3]
    M = T[:3, :3] @ Rk.T  # ~ Rz(yaw)
    yaw = math.atan2(M[1, 0] - M[0, 1], M[0, 0] + M[1, 1])
    return k, float(T[0, 3]), float(T[1, 3]), yaw, tilt
