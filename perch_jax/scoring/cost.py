"""Explanation-cost terms (thesis Eq. 3.1-3.3, 4.1-4.5), vmapped over a batch of hypotheses.

All clouds here are sampled on the scoring image's pixel grid: the observed cloud I has one point
per valid pixel (its depth on that pixel's ray), a rendered cloud R one point per pixel its object
covers. The outlier test of Eq. 3.2 -- "no point of the other cloud within delta in 3D" -- is then
evaluated exactly by looking at the other cloud's points in a (2r+1) x (2r+1) pixel window, where
the window radius r is large enough that no point outside it can be within delta:

  for points p, q with |p - q| <= delta, both at depth >= z_min, their pixel columns differ by at
  most  f * delta * sqrt(1 + t^2) / z_min,  t = the largest |x/z| of a pixel ray,

(and likewise for rows with fy). :func:`window_radius` computes r from delta, the intrinsics and
z_min; the scorer picks z_min from the observed scene and the hypotheses, so the counts equal
exact 3D nearest-neighbour counts (tests compare them with scipy KD-trees). If the bound asks for
more than MAX_RADIUS pixels the test is limited to MAX_RADIUS and the result says so.

Per hypothesis (one new object O with rendered depth D in its ROI, added to a parent scene with
depth Dp) the kernel returns counts:

  n_drawn     pixels the object covers on its own
  n_occluding pixels where it would hide the parent (D < Dp - tau): non-zero means the successor
              breaks monotonicity (R_{i-1} must be a subset of R_i) and is pruned
  n_visible   |dR|: pixels where it is the nearest surface (D < Dp)
  n_clutter   |dC|: visible pixels whose observed point lies in front of it by more than delta
              (C-PERCH: observed points occluding the object), counted when clutter mode is on
  n_r, j_r    |dR|C| and its points with no observed point within delta       (dJ_r, Eq. 3.3/4.4)
  n_o, j_o    |I n V(O)| and its points with no point of dR|C within delta     (dJ_o, Eq. 3.3/4.3)
  res_explained  points of the parent's residual set U that O's volume or surface explains

V(O) is the set of points with signed distance to the model surface <= delta (volume.py).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
from jax import lax

MAX_RADIUS = 4
COUNTS = ("n_drawn", "n_occluding", "n_visible", "n_clutter", "n_r", "j_r", "n_o", "j_o", "res_explained")


def window_radius(delta: float, f: float, t_max: float, z_min: float) -> int:
    """Pixel radius r such that every pair of points within delta lies within r pixels.

    Args:
      delta: outlier threshold (m); f: focal length in pixels (fx or fy); t_max: largest |x/z|
        (or |y/z|) of a pixel-centre ray; z_min: smallest depth of the points involved (m).
    """
    if z_min <= 0:
        return MAX_RADIUS + 1
    return int(math.floor(f * delta * math.sqrt(1 + t_max * t_max) / z_min + 1e-9))


def sdf_lookup(bank, model, points):
    """Nearest-voxel signed distance of model-frame points.

    Args:
      bank: dict with ``sdf`` (G,) float32 all models' grids flattened and concatenated, and
        ``table`` (n_models, 8) float32 rows (offset, nx, ny, nz, ox, oy, oz, spacing).
      model: () int32 model index; points: (3, ...) model-frame points.
    Returns:
      (...) float32 signed distance (1.0 off the grid).
    """
    row = bank["table"][model]
    off, nx, ny, nz = row[0], row[1], row[2], row[3]
    o = row[4:7]
    sp = row[7]
    ix = jnp.round((points[0] - o[0]) / sp)
    iy = jnp.round((points[1] - o[1]) / sp)
    iz = jnp.round((points[2] - o[2]) / sp)
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny) & (iz >= 0) & (iz < nz)
    flat = off + (jnp.clip(ix, 0, nx - 1) * ny + jnp.clip(iy, 0, ny - 1)) * nz + jnp.clip(iz, 0, nz - 1)
    val = bank["sdf"][flat.astype(jnp.int32)]
    return jnp.where(inside, val, 1.0)


def _count_all(masks):
    """Sum several (h, w) boolean masks in ONE variadic reduction.

    Separate ``.sum()`` calls would each re-run the fused computation that produces the masks
    (XLA duplicates producers into every reduction); one reduce over all operands runs it once.
    """
    ops = tuple(m.astype(jnp.int32) for m in masks)
    init = tuple(jnp.int32(0) for _ in ops)
    return lax.reduce(ops, init, lambda a, b: tuple(x + y for x, y in zip(a, b)), (0, 1))


def _window_offsets(rv: int, ru: int):
    return [(dv, du) for dv in range(-rv, rv + 1) for du in range(-ru, ru + 1)]


@functools.partial(jax.jit, static_argnames=("roi", "radius", "pad"))
def edge_counts(depth, origins, poses, models, contexts, scene, parent, bank, params, *, roi, radius, pad):
    """Cost counts for B single-object additions, each to its own context: an observed scene and a
    parent partial scene of it, one of K stacked contexts (K = 1 for one search's call; more
    when the calls of concurrent searches share one device call, see scoring.device).

    Args:
      depth: (B, h, w) float32 rendered depth of each new object in its ROI (inf = not covered).
      origins: (B, 2) int32 image (row, column) of each ROI.
      poses: (B, 4, 4) float32 camera-from-model; models: (B,) int32 model index into ``bank``.
      contexts: (B,) int32 index in [0, K) of each candidate's context.
      scene: dict of K stacked padded observed arrays, each padded by ``pad`` pixels on every side:
        ``points`` (K, 3, H+2p, W+2p) float32 camera-frame observed points (0 where missing),
        ``valid`` (K, H+2p, W+2p) bool.
      parent: dict ``depth`` (K, H+2p, W+2p) float32 parent scene depth (inf where empty) and
        ``residual`` (K, H+2p, W+2p) bool parent residual set U (all False when unused).
      bank: model bank for :func:`sdf_lookup`.
      params: (K, 7) float32 rows (delta, tau, clutter on (0/1), fx, fy, cx, cy).
      roi: static (h, w); radius: static (rv, ru) window radii (<= pad); pad: static padding.
    Returns:
      (B, len(COUNTS)) int32 counts, in the order of COUNTS. A candidate's counts depend on its
      own row and context only, not on what else is in the batch.
    """
    h, w = roi
    rv, ru = radius
    offsets = _window_offsets(rv, ru)

    def one(D, org, pose, model, k):
        prm = params[k]
        delta, tau, clutter_on = prm[0], prm[1], prm[2] > 0.5
        fx, fy, cx, cy = prm[3], prm[4], prm[5], prm[6]
        d2max = delta * delta
        r0, c0 = org[0], org[1]
        # Observed neighbourhood: ROI plus the window radius.
        Q = lax.dynamic_slice(scene["points"], (k, 0, r0 + pad - rv, c0 + pad - ru), (1, 3, h + 2 * rv, w + 2 * ru))[0]
        V = lax.dynamic_slice(scene["valid"], (k, r0 + pad - rv, c0 + pad - ru), (1, h + 2 * rv, w + 2 * ru))[0]
        Dp = lax.dynamic_slice(parent["depth"], (k, r0 + pad, c0 + pad), (1, h, w))[0]
        U = lax.dynamic_slice(parent["residual"], (k, r0 + pad, c0 + pad), (1, h, w))[0]
        # Ray directions (x/z, y/z) of the neighbourhood's pixels.
        ii = (r0 - rv + jnp.arange(h + 2 * rv)).astype(jnp.float32)[:, None]
        jj = (c0 - ru + jnp.arange(w + 2 * ru)).astype(jnp.float32)[None, :]
        ry, rx = (ii - cy) / fy, (jj - cx) / fx  # (h+2rv, 1), (1, w+2ru)
        centre = (slice(rv, rv + h), slice(ru, ru + w))
        Qc = Q[(slice(None),) + centre]
        Vc = V[centre]
        drawn = jnp.isfinite(D)
        occluding = drawn & jnp.isfinite(Dp) & (D < Dp - tau)
        visible = drawn & (D < Dp)
        clutter = visible & Vc & (Qc[2] < D - delta) & clutter_on
        vis_c = visible & ~clutter
        # dR|C as points; far away where absent so that no distance test passes.
        Dm = jnp.where(vis_c, D, 1e6)
        px, py, pz = Dm * rx[:, ru : ru + w], Dm * ry[rv : rv + h, :], Dm
        # Rendered points explained by an observed point in the window (j_r).
        exp_r = jnp.zeros((h, w), bool)
        for dv, du in offsets:
            q = Q[:, rv + dv : rv + dv + h, ru + du : ru + du + w]
            qv = V[rv + dv : rv + dv + h, ru + du : ru + du + w]
            d2 = (px - q[0]) ** 2 + (py - q[1]) ** 2 + (pz - q[2]) ** 2
            exp_r = exp_r | (qv & (d2 <= d2max))
        # Observed points explained by a rendered point of dR|C in the window (j_o, residual).
        Dpad = jnp.pad(Dm, ((rv, rv), (ru, ru)), constant_values=1e6)
        exp_o = jnp.zeros((h, w), bool)
        for dv, du in offsets:
            Ds = Dpad[rv - dv : rv - dv + h, ru - du : ru - du + w]
            sx = Ds * rx[:, ru - du : ru - du + w]
            sy = Ds * ry[rv - dv : rv - dv + h, :]
            d2 = (sx - Qc[0]) ** 2 + (sy - Qc[1]) ** 2 + (Ds - Qc[2]) ** 2
            exp_o = exp_o | (d2 <= d2max)
        # Observed points inside the object's volume: transform into the model frame.
        R, t = pose[:3, :3], pose[:3, 3]
        rel = Qc - t[:, None, None]
        qm = jnp.stack([R[0, i] * rel[0] + R[1, i] * rel[1] + R[2, i] * rel[2] for i in range(3)])
        in_v = Vc & (sdf_lookup(bank, model, qm) <= delta)
        masks = (drawn, occluding, visible, clutter, vis_c, vis_c & ~exp_r, in_v, in_v & ~exp_o, U & Vc & (in_v | exp_o))
        return jnp.stack(_count_all(masks))

    return jax.vmap(one)(depth, origins, poses, models, contexts)


@functools.partial(jax.jit, static_argnames=("radius", "pad"))
def scene_masks(depth, scene, params, *, radius, pad):
    """Full-image explanation masks of a composed scene (for Eq. 3.1 and the residual set).

    Args:
      depth: (H, W) float32 rendered scene depth (inf where empty).
      scene: padded observed arrays as in :func:`edge_counts`.
      params: as in :func:`edge_counts`.
      radius: static (rv, ru); pad: static padding of the scene arrays.
    Returns:
      rendered_outlier: (H, W) bool rendered points with no observed point within delta.
      observed_outlier: (H, W) bool valid observed points with no rendered point within delta.
    """
    H, W = depth.shape
    rv, ru = radius
    delta = params[0]
    fx, fy, cx, cy = params[3], params[4], params[5], params[6]
    d2max = delta * delta
    Q = scene["points"][:, pad - rv : pad + H + rv, pad - ru : pad + W + ru]
    V = scene["valid"][pad - rv : pad + H + rv, pad - ru : pad + W + ru]
    ii = (jnp.arange(H + 2 * rv) - rv).astype(jnp.float32)[:, None]
    jj = (jnp.arange(W + 2 * ru) - ru).astype(jnp.float32)[None, :]
    ry, rx = (ii - cy) / fy, (jj - cx) / fx
    drawn = jnp.isfinite(depth)
    Dm = jnp.where(drawn, depth, 1e6)
    px, py, pz = Dm * rx[:, ru : ru + W], Dm * ry[rv : rv + H, :], Dm
    Qc = Q[:, rv : rv + H, ru : ru + W]
    Vc = V[rv : rv + H, ru : ru + W]
    exp_r = jnp.zeros((H, W), bool)
    exp_o = jnp.zeros((H, W), bool)
    Dpad = jnp.pad(Dm, ((rv, rv), (ru, ru)), constant_values=1e6)
    for dv, du in _window_offsets(rv, ru):
        q = Q[:, rv + dv : rv + dv + H, ru + du : ru + du + W]
        qv = V[rv + dv : rv + dv + H, ru + du : ru + du + W]
        d2 = (px - q[0]) ** 2 + (py - q[1]) ** 2 + (pz - q[2]) ** 2
        exp_r = exp_r | (qv & (d2 <= d2max))
        Ds = Dpad[rv - dv : rv - dv + H, ru - du : ru - du + W]
        d2 = (Ds * rx[:, ru - du : ru - du + W] - Qc[0]) ** 2 + (Ds * ry[rv - dv : rv - dv + H, :] - Qc[1]) ** 2 + (Ds - Qc[2]) ** 2
        exp_o = exp_o | (d2 <= d2max)
    return drawn & ~exp_r, Vc & ~exp_o


@jax.jit
def volume_mask(points, valid, pose, model, bank, delta):
    """(H, W) bool: valid observed points inside V(O) for an object at ``pose``.

    Args:
      points: (3, H, W) observed points; valid: (H, W) bool; pose: (4, 4); model: () int32.
    """
    R, t = pose[:3, :3], pose[:3, 3]
    qm = jnp.einsum("ji,jhw->ihw", R, points - t[:, None, None])
    return valid & (sdf_lookup(bank, model, qm) <= delta)
