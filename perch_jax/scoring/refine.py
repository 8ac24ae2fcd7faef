"""Batched local refinement of single-object hypotheses on the table, in JAX.

PERCH places objects on a coarse grid and compensates by refining each placement with ICP
restricted to half the grid step (thesis Sec. 3.6.2). Refining every hypothesis one at a time on
the host is too slow for thousands of them, so this module refines a whole batch at once with
projective data association (as in KinectFusion): each camera-facing surface sample of a
hypothesis is moved
by the current estimate, projected into the observed image, and paired with the observed point at
that pixel when they are closer than ``max_dist``; a planar motion (dx, dy, dyaw about the
object's vertical axis) then minimises the point-to-plane distances to the observed surface
(observed normals from the depth image), by Gauss-Newton with damping. The motion is clamped to
half a grid step and half a yaw step.

Shapes: B hypotheses of N model surface samples; the observed arrays are padded like the
scorer's scene arrays.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np


def observed_normals(points: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(3, H, W) unit normals of an organised point cloud (central differences), and their validity."""
    P = np.asarray(points, np.float64)
    ok = np.asarray(valid, bool)
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, :, 1:-1] = P[:, :, 2:] - P[:, :, :-2]
    dv[:, 1:-1, :] = P[:, 2:, :] - P[:, :-2, :]
    okn = np.zeros_like(ok)
    okn[1:-1, 1:-1] = ok[1:-1, 2:] & ok[1:-1, :-2] & ok[2:, 1:-1] & ok[:-2, 1:-1] & ok[1:-1, 1:-1]
    # reject normals across depth jumps
    jump = (np.abs(du[2]) > 0.02) | (np.abs(dv[2]) > 0.02)
    n = np.cross(du, dv, axis=0)
    nn = np.linalg.norm(n, axis=0)
    okn &= (nn > 1e-12) & ~jump
    n = n / np.maximum(nn, 1e-12)
    # orient towards the camera
    flip = (n * P).sum(0) > 0
    n[:, flip] *= -1
    n[:, ~okn] = 0
    return n.astype(np.float32), okn


def _solve3(A, g):
    """Solve the symmetric 3x3 system A x = g by the adjugate (no LAPACK call per hypothesis)."""
    a, b, c, d, e, f = A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2]
    c00 = d * f - e * e
    c01 = c * e - b * f
    c02 = b * e - c * d
    c11 = a * f - c * c
    c12 = b * c - a * e
    c22 = a * d - b * b
    det = a * c00 + b * c01 + c * c02
    inv = 1.0 / jnp.where(jnp.abs(det) > 1e-30, det, 1e-30)
    return jnp.stack(
        [
            (c00 * g[0] + c01 * g[1] + c02 * g[2]) * inv,
            (c01 * g[0] + c11 * g[1] + c12 * g[2]) * inv,
            (c02 * g[0] + c12 * g[1] + c22 * g[2]) * inv,
        ]
    )


def observed_table(scene_pts, scene_nrm, scene_ok, T_ct):
    """(H+2p, W+2p, 8) observed x, y, z, normal x, y, z (camera frame), ok, 0: one gather per pixel."""
    return jnp.concatenate(
        [
            jnp.moveaxis(scene_pts, 0, -1),
            jnp.moveaxis(scene_nrm, 0, -1),
            scene_ok[..., None].astype(jnp.float32),
            jnp.zeros(scene_ok.shape + (1,), jnp.float32),
        ],
        -1,
    )


def _facing(P, pts_m, nrm_m):
    """Camera-frame samples (px, py, pz) (N,) each of pose P (4, 4), and which face the camera
    (N,) bool, written componentwise (XLA fuses them into the ICP's sums)."""
    X, Y, Z = pts_m[:, 0], pts_m[:, 1], pts_m[:, 2]
    px = P[0, 0] * X + P[0, 1] * Y + P[0, 2] * Z + P[0, 3]
    py = P[1, 0] * X + P[1, 1] * Y + P[1, 2] * Z + P[1, 3]
    pz = P[2, 0] * X + P[2, 1] * Y + P[2, 2] * Z + P[2, 3]
    nxc = P[0, 0] * nrm_m[:, 0] + P[0, 1] * nrm_m[:, 1] + P[0, 2] * nrm_m[:, 2]
    nyc = P[1, 0] * nrm_m[:, 0] + P[1, 1] * nrm_m[:, 1] + P[1, 2] * nrm_m[:, 2]
    nzc = P[2, 0] * nrm_m[:, 0] + P[2, 1] * nrm_m[:, 1] + P[2, 2] * nrm_m[:, 2]
    return px, py, pz, (nxc * px + nyc * py + nzc * pz < 0) & (pz > 1e-2)


def _compact(px, py, pz, ok, keep):
    """The samples facing the camera moved to the front: (keep,) each of px, py, pz and ok (the
    unused slots False), from (S,) each; ``keep`` None leaves them as they are. A pose with more
    than ``keep`` facing samples loses the rest: the caller reruns those (see Scorer._icp_batches).
    The kernels' sums then run over ``keep`` samples instead of S (the same terms, summed in
    another order)."""
    if keep is None:
        return px, py, pz, ok
    k = jnp.flatnonzero(ok, size=keep, fill_value=0)
    used = jnp.arange(keep) < jnp.sum(ok)
    return px[k], py[k], pz[k], used


def _associate(qx, qy, qz, ok0, T_ct, scene, intr, max_dist, pad):
    """Projective data association of table-frame samples (N,) each: each is projected into the
    observed image and paired with the observed point at its pixel. Returns (close (N,) bool: a
    pair within ``max_dist``, r (N,) the point-to-plane residual, (tx, ty, tz) the observed
    normals in the table frame)."""
    fx, fy, cx, cy = intr[0], intr[1], intr[2], intr[3]
    R, t = T_ct[:3, :3], T_ct[:3, 3]
    Hs, Ws, Wp = scene.shape[0] - 2 * pad, scene.shape[1] - 2 * pad, scene.shape[1]
    cxq = R[0, 0] * qx + R[0, 1] * qy + R[0, 2] * qz + t[0]
    cyq = R[1, 0] * qx + R[1, 1] * qy + R[1, 2] * qz + t[1]
    czq = R[2, 0] * qx + R[2, 1] * qy + R[2, 2] * qz + t[2]
    zs = jnp.where(czq > 1e-3, czq, 1.0)
    u = jnp.round(fx * cxq / zs + cx).astype(jnp.int32)
    v = jnp.round(fy * cyq / zs + cy).astype(jnp.int32)
    inb = ok0 & (czq > 1e-3) & (u >= 0) & (u < Ws) & (v >= 0) & (v < Hs)
    o = scene.reshape(-1, 8)[(jnp.clip(v, 0, Hs - 1) + pad) * Wp + jnp.clip(u, 0, Ws - 1) + pad]
    ex, ey, ez = cxq - o[:, 0], cyq - o[:, 1], czq - o[:, 2]
    nx, ny, nz = o[:, 3], o[:, 4], o[:, 5]
    close = inb & (o[:, 6] > 0.5) & (ex * ex + ey * ey + ez * ez < max_dist * max_dist)
    r = ex * nx + ey * ny + ez * nz
    tx = R[0, 0] * nx + R[1, 0] * ny + R[2, 0] * nz
    ty = R[0, 1] * nx + R[1, 1] * ny + R[2, 1] * nz
    tz = R[0, 2] * nx + R[1, 2] * ny + R[2, 2] * nz
    return close, r, (tx, ty, tz)


@functools.partial(jax.jit, static_argnames=("iterations", "pad", "keep"))
def icp_planar_points(pts_m, nrm_m, poses, centres, T_ct, scene, intr, limits, *, iterations, pad, keep=None):
    """Planar projective point-to-plane ICP of model surface samples, no rendering needed.

    Each hypothesis uses the samples whose normal faces the camera (self-occlusion of concave
    parts is ignored: this only seeds the exact, rendered scoring that follows).

    Args:
      pts_m, nrm_m: (N, 3) float32 model-frame surface samples and their outward normals.
      poses: (B, 4, 4) float32 camera-from-model of the hypotheses; centres: (B, 2) table x-y of
        their model origins (the turn centres).
      T_ct: (4, 4) float32 camera-from-table; scene: (H+2p, W+2p, 8) float32 from
        :func:`observed_table`; intr: (4,) fx, fy, cx, cy; limits: (4,) max_dist (m), max_shift
        (m, per axis), max_turn (rad), damping; iterations, pad: static; keep: static, None or
        how many facing samples a hypothesis pairs at most (see :func:`_compact`).
    Returns:
      motion: (B, 3) (dx, dy, dyaw); matches: (B,) int32 correspondences; facing: (B,) int32
      samples facing the camera.
    """
    max_dist, max_shift, max_turn, damp = limits[0], limits[1], limits[2], limits[3]
    R, t = T_ct[:3, :3], T_ct[:3, 3]

    def one(P, c):
        px, py, pz, ok_all = _facing(P, pts_m, nrm_m)
        px, py, pz, ok0 = _compact(px, py, pz, ok_all, keep)
        dxc, dyc, dzc = px - t[0], py - t[1], pz - t[2]
        tx = R[0, 0] * dxc + R[1, 0] * dyc + R[2, 0] * dzc
        ty = R[0, 1] * dxc + R[1, 1] * dyc + R[2, 1] * dzc
        tz = R[0, 2] * dxc + R[1, 2] * dyc + R[2, 2] * dzc
        rx, ry = tx - c[0], ty - c[1]

        def step(m, _):
            dx, dy, th = m[0], m[1], m[2]
            cs, sn = jnp.cos(th), jnp.sin(th)
            qx = cs * rx - sn * ry + c[0] + dx
            qy = sn * rx + cs * ry + c[1] + dy
            close, r, (ntx, nty, _) = _associate(qx, qy, tz, ok0, T_ct, scene, intr, max_dist, pad)
            jt = ntx * (-(sn * rx + cs * ry)) + nty * (cs * rx - sn * ry)
            wgt = close.astype(jnp.float32)
            J = (ntx, nty, jt)
            A = jnp.stack([jnp.stack([jnp.sum(wgt * J[a] * J[b]) for b in range(3)]) for a in range(3)]) + damp * jnp.eye(3)
            g = jnp.stack([jnp.sum(wgt * J[a] * r) for a in range(3)])
            new = m - _solve3(A, g)
            # each axis within half a grid step: the refined pose stays in its grid cell
            new = jnp.stack(
                [jnp.clip(new[0], -max_shift, max_shift), jnp.clip(new[1], -max_shift, max_shift), jnp.clip(new[2], -max_turn, max_turn)]
            )
            return new, jnp.sum(close).astype(jnp.int32)

        m, counts = jax.lax.scan(step, jnp.zeros(3, jnp.float32), None, length=iterations)
        return m, counts[-1], jnp.sum(ok_all).astype(jnp.int32)

    return jax.vmap(one)(poses, centres)


def _rotvec(w):
    """(3, 3) rotation of a rotation vector (Rodrigues)."""
    th = jnp.sqrt(jnp.sum(w * w) + 1e-24)
    k = w / th
    K = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return jnp.eye(3) + jnp.sin(th) * K + (1 - jnp.cos(th)) * (K @ K)


@functools.partial(jax.jit, static_argnames=("iterations", "pad", "keep"))
def icp_local_points(pts_m, nrm_m, poses, T_ct, scene, intr, limits, *, iterations, pad, keep=None):
    """Local 6-DoF projective point-to-plane ICP of model surface samples, no rendering needed.

    The motion is a rotation vector (rx, ry, rz) about the model origin and a translation
    (tx, ty, tz), both in the table frame, solved by damped Gauss-Newton and clamped per axis:
    |tx|, |ty| <= max_shift, |tz| <= max_lift, |rz| <= max_turn, |rx|, |ry| <= max_tilt. Real frames
    need the out-of-plane freedom: the objects' contact with the fitted plane is off by up to a
    centimetre and several degrees (sensor bias and distortion, scanned mesh bottoms), which a
    pose held exactly on the plane cannot absorb at an outlier threshold of a few millimetres.

    Args:
      pts_m, nrm_m: (N, 3) float32 model-frame surface samples and their outward normals.
      poses: (B, 4, 4) float32 camera-from-model of the hypotheses.
      T_ct: (4, 4) float32 camera-from-table; scene: (H+2p, W+2p, 8) float32 from
        :func:`observed_table`; intr: (4,) fx, fy, cx, cy; limits: (6,) max_dist (m), max_shift
        (m), max_lift (m), max_turn (rad), max_tilt (rad), damping; iterations, pad, keep:
        static, as in :func:`icp_planar_points`.
    Returns:
      motion: (B, 6) (rx, ry, rz, tx, ty, tz); matches: (B,) int32 correspondences; facing: (B,)
      int32 samples facing the camera.

    Written componentwise, as :func:`icp_planar_points` is: XLA fuses the per-sample products
    into the normal equations' sums, where (N, 6) matrix products per hypothesis did not (twice
    as fast on 2 CPU cores, the same motions to float32 rounding; BENCHMARKS.md, "Set-up speed").
    """
    max_dist, max_shift, max_lift, max_turn, max_tilt, damp = (limits[k] for k in range(6))
    lo = jnp.stack([-max_tilt, -max_tilt, -max_turn, -max_shift, -max_shift, -max_lift])
    R, t = T_ct[:3, :3], T_ct[:3, 3]

    def one(P):
        pcx, pcy, pcz, ok_all = _facing(P, pts_m, nrm_m)
        pcx, pcy, pcz, ok0 = _compact(pcx, pcy, pcz, ok_all, keep)
        dx, dy, dz = pcx - t[0], pcy - t[1], pcz - t[2]
        # table frame, relative to the model origin o
        o = (P[:3, 3] - t) @ R
        ax = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz - o[0]
        ay = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz - o[1]
        az = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz - o[2]

        def step(m, _):
            Rm = _rotvec(m[:3])
            # q - o - m[3:] (the rotated offset) and q itself, table frame
            bx = Rm[0, 0] * ax + Rm[0, 1] * ay + Rm[0, 2] * az
            by = Rm[1, 0] * ax + Rm[1, 1] * ay + Rm[1, 2] * az
            bz = Rm[2, 0] * ax + Rm[2, 1] * ay + Rm[2, 2] * az
            qx, qy, qz = bx + o[0] + m[3], by + o[1] + m[4], bz + o[2] + m[5]
            close, r, (tx, ty, tz) = _associate(qx, qy, qz, ok0, T_ct, scene, intr, max_dist, pad)
            # Jacobian rows: (b x n_t, n_t)
            J = (by * tz - bz * ty, bz * tx - bx * tz, bx * ty - by * tx, tx, ty, tz)
            wgt = close.astype(jnp.float32)
            WJ = [wgt * j for j in J]
            S = {(a, b): jnp.sum(WJ[a] * J[b]) for a in range(6) for b in range(a, 6)}  # the 21 distinct entries
            A = jnp.stack([jnp.stack([S[min(a, b), max(a, b)] for b in range(6)]) for a in range(6)]) + damp * jnp.eye(6)
            g = jnp.stack([jnp.sum(WJ[a] * r) for a in range(6)])
            new = jnp.clip(m - jnp.linalg.solve(A, g), lo, -lo)
            return new, jnp.sum(close).astype(jnp.int32)

        m, counts = jax.lax.scan(step, jnp.zeros(6, jnp.float32), None, length=iterations)
        return m, counts[-1], jnp.sum(ok_all).astype(jnp.int32)

    return jax.vmap(one)(poses)
