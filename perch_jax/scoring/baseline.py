"""The benchmark baseline: the same scoring work with Open3D ray casting and NumPy.

What a careful engineer would write without JAX: Open3D's ``RaycastingScene`` (Embree BVH built
once per model) casts all of a batch's rays in one call, restricted to each hypothesis's ROI, and
the cost terms are computed with vectorised NumPy over the whole batch. It does the same work as
:class:`perch_jax.scoring.scorer.Scorer`: the same ROIs (the projected bounding box of the render mesh's
vertices plus the window radius, the batch maximum rounded up to 8 pixels), the same rays, the
same exact window test for the delta-ball outliers, the same V(O) voxel lookup and the same counts.
Its counts agree with the scorer's (tests check that), so the benchmark compares engines, not
definitions.
"""

from __future__ import annotations

import ctypes
import os

import numpy as np

from perch_jax.scoring import cost as C


def import_open3d():
    """Import open3d, preloading the libusb that its wheel links (from the libusb-package wheel)."""
    try:
        import libusb_package

        lib = os.path.join(os.path.dirname(libusb_package.__file__), "libusb-1.0.so")
        if os.path.exists(lib):
            ctypes.CDLL(lib, mode=ctypes.RTLD_GLOBAL)
    except ImportError:
        pass
    import open3d

    return open3d


class BaselineScorer:
    """Open3D + NumPy scorer for single-object hypotheses against one observed scene.

    Args:
      models: {model id: ObjectModel}.
      scene: a registered scene of a :class:`perch_jax.scoring.scorer.Scorer` (its scoring camera, depth,
        delta and window radius are reused, so both score the very same clouds).
    """

    def __init__(self, models: dict, scene):
        o3d = import_open3d()
        self.o3d = o3d
        self.scene = scene
        self.models = models
        self.raycast = {}
        for mid, m in models.items():
            rs = o3d.t.geometry.RaycastingScene()
            rs.add_triangles(
                o3d.core.Tensor(np.asarray(m.render.vertices, np.float32)), o3d.core.Tensor(np.asarray(m.render.faces, np.uint32))
            )
            self.raycast[mid] = rs
        cam = scene.camera
        self.cam = cam
        depth = scene.depth
        self.valid = depth > 0
        pts = cam.backproject(depth).astype(np.float32)
        pts[~self.valid] = 0
        pad = C.MAX_RADIUS
        self.pad = pad
        self.points = np.pad(pts, ((pad, pad), (pad, pad), (0, 0)))
        self.valid_p = np.pad(self.valid, pad)

    def roi(self, mid: str, poses: np.ndarray):
        """Per-pose ROI origins (B, 2) and the ROI size (h, w), as the scorer chooses them."""
        cam = self.cam
        v = np.asarray(self.models[mid].render.vertices, np.float32)
        X = np.einsum("bij,vj->bvi", poses[:, :3, :3], v) + poses[:, None, :3, 3]
        z = np.maximum(X[..., 2], 1e-6)
        u = cam.fx * X[..., 0] / z + cam.cx
        w_ = cam.fy * X[..., 1] / z + cam.cy
        rv, ru = self.scene.radius
        m = max(rv, ru)
        r0 = np.clip(np.ceil(w_.min(1)) - m, 0, cam.height - 1).astype(int)
        r1 = np.clip(np.floor(w_.max(1)) + m, 0, cam.height - 1).astype(int)
        c0 = np.clip(np.ceil(u.min(1)) - m, 0, cam.width - 1).astype(int)
        c1 = np.clip(np.floor(u.max(1)) + m, 0, cam.width - 1).astype(int)
        h = min(cam.height, -(-int((r1 - r0 + 1).max()) // 8) * 8)
        w = min(cam.width, -(-int((c1 - c0 + 1).max()) // 8) * 8)
        org = np.stack([np.minimum(r0, cam.height - h), np.minimum(c0, cam.width - w)], 1)
        return org, (h, w)

    def render(self, mid: str, poses: np.ndarray, origins: np.ndarray, roi):
        """(B, h, w) float32 ROI depth (inf = miss) by one Open3D cast of all the batch's rays."""
        cam = self.cam
        h, w = roi
        B = len(poses)
        ii = origins[:, 0, None, None] + np.arange(h)[None, :, None]
        jj = origins[:, 1, None, None] + np.arange(w)[None, None, :]
        d = np.empty((B, h, w, 3), np.float32)
        d[..., 0] = (jj - cam.cx) / cam.fx
        d[..., 1] = (ii - cam.cy) / cam.fy
        d[..., 2] = 1.0
        Rt = np.transpose(poses[:, :3, :3], (0, 2, 1))
        o = -np.einsum("bij,bj->bi", Rt, poses[:, :3, 3])
        dm = np.einsum("bij,bhwj->bhwi", Rt, d)
        rays = np.empty((B, h, w, 6), np.float32)
        rays[..., :3] = o[:, None, None, :]
        rays[..., 3:] = dm
        hit = self.raycast[mid].cast_rays(self.o3d.core.Tensor(rays.reshape(-1, 6)))
        t = hit["t_hit"].numpy().reshape(B, h, w)  # along d, whose z is 1: t is the depth
        return t.astype(np.float32)

    def counts(self, mid: str, poses: np.ndarray, depth: np.ndarray, origins: np.ndarray, parent_depth: np.ndarray | None = None):
        """(B, len(COUNTS)) int counts, as perch_jax.scoring.cost.edge_counts (without clutter/residual)."""
        cam = self.cam
        sc = self.scene
        B, h, w = depth.shape
        rv, ru = sc.radius
        pad = self.pad
        delta = sc.delta
        d2max = np.float32(delta * delta)
        # Neighbourhood of each ROI: (B, h+2rv, w+2ru) observed points and validity.
        ri = origins[:, 0, None] + pad - rv + np.arange(h + 2 * rv)[None, :]
        ci = origins[:, 1, None] + pad - ru + np.arange(w + 2 * ru)[None, :]
        Q = self.points[ri[:, :, None], ci[:, None, :]]  # (B, H', W', 3)
        V = self.valid_p[ri[:, :, None], ci[:, None, :]]
        if parent_depth is None:
            Dp = np.full((B, h, w), np.inf, np.float32)
        else:
            pp = np.pad(parent_depth, pad, constant_values=np.inf)
            Dp = pp[(ri[:, rv : rv + h])[:, :, None], (ci[:, ru : ru + w])[:, None, :]]
        ii = (origins[:, 0, None] - rv + np.arange(h + 2 * rv)[None, :]).astype(np.float32)
        jj = (origins[:, 1, None] - ru + np.arange(w + 2 * ru)[None, :]).astype(np.float32)
        ry = ((ii - cam.cy) / cam.fy)[:, :, None]  # (B, H', 1)
        rx = ((jj - cam.cx) / cam.fx)[:, None, :]  # (B, 1, W')
        Qc = Q[:, rv : rv + h, ru : ru + w]
        Vc = V[:, rv : rv + h, ru : ru + w]
        drawn = np.isfinite(depth)
        occluding = drawn & np.isfinite(Dp) & (depth < Dp - 0.001)
        visible = drawn & (depth < Dp)
        Dm = np.where(visible, depth, np.float32(1e6))
        px = Dm * rx[:, :, ru : ru + w]
        py = Dm * ry[:, rv : rv + h, :]
        exp_r = np.zeros((B, h, w), bool)
        for dv in range(-rv, rv + 1):
            for du in range(-ru, ru + 1):
                q = Q[:, rv + dv : rv + dv + h, ru + du : ru + du + w]
                d2 = (px - q[..., 0]) ** 2 + (py - q[..., 1]) ** 2 + (Dm - q[..., 2]) ** 2
                exp_r |= V[:, rv + dv : rv + dv + h, ru + du : ru + du + w] & (d2 <= d2max)
        Dpad = np.pad(Dm, ((0, 0), (rv, rv), (ru, ru)), constant_values=np.float32(1e6))
        exp_o = np.zeros((B, h, w), bool)
        for dv in range(-rv, rv + 1):
            for du in range(-ru, ru + 1):
                Ds = Dpad[:, rv - dv : rv - dv + h, ru - du : ru - du + w]
                d2 = (
                    (Ds * rx[:, :, ru - du : ru - du + w] - Qc[..., 0]) ** 2
                    + (Ds * ry[:, rv - dv : rv - dv + h, :] - Qc[..., 1]) ** 2
                    + (Ds - Qc[..., 2]) ** 2
                )
                exp_o |= d2 <= d2max
        vol = self.models[mid].volume
        Rm = poses[:, :3, :3].astype(np.float32)
        qm = np.einsum("bji,bhwj->bhwi", Rm, Qc - poses[:, None, None, :3, 3].astype(np.float32))
        in_v = Vc & (vol.lookup(qm) <= delta)
        out = np.stack(
            [
                drawn.sum((1, 2)),
                occluding.sum((1, 2)),
                visible.sum((1, 2)),
                np.zeros(B, int),
                visible.sum((1, 2)),
                (visible & ~exp_r).sum((1, 2)),
                in_v.sum((1, 2)),
                (in_v & ~exp_o).sum((1, 2)),
                np.zeros(B, int),
            ],
            1,
        )
        return out

    def score(self, mid: str, poses: np.ndarray, parent_depth: np.ndarray | None = None, chunk: int = 64) -> np.ndarray:
        """Render and score a batch: (B, len(COUNTS)) counts.

        All the batch's rays go to Open3D in one call; the NumPy cost runs in chunks of ``chunk``
        hypotheses so that its temporaries stay in cache (measured faster than one pass over the
        whole batch, and memory stays bounded).
        """
        poses = np.asarray(poses, np.float32)
        origins, roi = self.roi(mid, poses)
        depth = self.render(mid, poses, origins, roi)
        out = [
            self.counts(mid, poses[s : s + chunk], depth[s : s + chunk], origins[s : s + chunk], parent_depth)
            for s in range(0, len(poses), chunk)
        ]
        return np.concatenate(out)
