"""The scorer: batches of hypotheses in, explanation-cost terms out.

This is the one interface the search talks to, in process or (through the service) over HTTP:
plain data in, plain data out, no JAX type crosses it.

    scorer = Scorer()
    scorer.add_model(model)                       # an ObjectModel, id = model.name
    scene = scorer.add_scene(observation)         # an observed-scene handle (a string)
    result = scorer.score(ScoreRequest(scene, model_ids=["can"] * B, poses=P))   # P: (B, 4, 4)
    result.counts["j_r"], result.cost()           # per-hypothesis terms, numpy arrays

A request adds candidate objects to a *parent* partial scene (empty by default: single-object
hypotheses). The parent's depth is composed by elementwise min of memoised single-object renders
(thesis Sec. 4.5.1). Candidates are grouped by model, cut into chunks of at most MAX_BATCH,
padded to batch buckets, and each chunk is rendered and scored on the device with static shapes
from a small set (batch bucket, ROI size, window radius), so a stream of requests of varying size
does not recompile.
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import math
import threading
import time

import jax.numpy as jnp
import numpy as np

from perch_jax.errors import InputError, NotFoundError
from perch_jax.geometry import render as R
from perch_jax.geometry.arrays import join_rows, take_rows, to_device
from perch_jax.geometry.camera import Camera
from perch_jax.geometry.jaxconfig import configure
from perch_jax.geometry.models import ObjectModel
from perch_jax.scene.observation import Observation, downsample, scoring_factor
from perch_jax.scoring import cost as C
from perch_jax.scoring.device import Chunk, Context, Device
from perch_jax.scoring.refine import observed_normals, observed_table
from perch_jax.scoring.requests import Placement, ScoreRequest, ScoreResult, edge_cost, pose_key

__all__ = ["MAX_HYPOTHESES", "Placement", "ScoreRequest", "ScoreResult", "Scorer", "ScorerConfig", "edge_cost", "pose_key"]

PAD = C.MAX_RADIUS
# the share of a model's ICP samples a pose's kernel pairs at most (those facing the camera; the
# poses with more are run again on all): the real frames' grid poses had 0.40-0.60 facing
FACING_KEEP = 0.625
MAX_HYPOTHESES = 1_000_000  # per request


@dataclasses.dataclass
class ScorerConfig:
    """Scorer settings.

    Attributes:
      delta: default outlier threshold of Eq. 3.2 (m); a scene may set its own.
      occlusion_tol: a candidate hides its parent where it is nearer by more than this (m).
      memo_bytes: memory for memoised single-object renders.
    """

    delta: float = 0.005
    occlusion_tol: float = 0.001
    memo_bytes: int = 256 << 20


def _drawn_boxes(rows: np.ndarray, cols: np.ndarray, origins: np.ndarray) -> np.ndarray:
    """(N, 4) int64 half-open image boxes (r0, c0, r1, c1) of each render's covered pixels.

    Args: rows (N, h) / cols (N, w) bool: ROI rows / columns with a drawn pixel
    (render.drawn_extent); origins (N, 2) ROI (row, column). Nothing drawn: (0, 0, 0, 0).
    """
    h, w = rows.shape[1], cols.shape[1]
    r0, r1 = rows.argmax(1), h - rows[:, ::-1].argmax(1)
    c0, c1 = cols.argmax(1), w - cols[:, ::-1].argmax(1)
    out = np.stack([r0 + origins[:, 0], c0 + origins[:, 1], r1 + origins[:, 0], c1 + origins[:, 1]], 1).astype(np.int64)
    out[~rows.any(1)] = 0
    return out


@dataclasses.dataclass
class _Scene:
    handle: str
    observation: Observation
    camera: Camera  # scoring camera
    depth: np.ndarray  # (h, w) scoring depth, 0 = missing
    delta: float
    radius: tuple[int, int]
    exact: bool
    arrays: dict  # device: points (3, H+2P, W+2P), valid (H+2P, W+2P)
    n_observed: int
    normals: dict  # device: "table" (H+2P, W+2P, 8) observed points, normals and validity for ICP
    roi: dict = dataclasses.field(default_factory=dict)  # model id -> sticky (h, w)
    parents: collections.OrderedDict = dataclasses.field(default_factory=collections.OrderedDict)


class Scorer:
    """Scores hypotheses against observed scenes (see the module docstring).

    ``device``: a scoring.device.Device shared with other Scorers (their concurrent cost-kernel
    calls are coalesced; models are uploaded once); by default one of its own.
    """

    def __init__(self, config: ScorerConfig | None = None, device: Device | None = None):
        configure()
        self.config = config or ScorerConfig()
        self.device = device if device is not None else Device(max_wait=0.0)
        self._models: dict[str, ObjectModel] = {}
        self._dev: dict[str, dict] = {}
        self._scenes: dict[str, _Scene] = {}
        self._memo: collections.OrderedDict = collections.OrderedDict()
        self._cands: dict[str, dict] = {}
        self._samples: dict = {}  # (model id, n) -> device surface samples and normals for ICP
        self._memo_bytes = 0
        self._lock = threading.RLock()
        self._ids = itertools.count(1)
        self.stats = collections.Counter()

    # -- models -------------------------------------------------------------------------------

    def add_model(self, model: ObjectModel, model_id: str | None = None) -> str:
        """Register a model; returns its id (its name unless given). Re-adding the same is a no-op."""
        mid = model_id or model.name
        with self._lock:
            old = self._models.get(mid)
            if old is not None and old.content_hash != model.content_hash:
                raise InputError("model_id", f"a different model is already registered as {mid!r}")
            if old is None:
                self._models[mid] = model
                self._dev[mid] = self.device.model(model)
        return mid

    def model(self, model_id: str) -> ObjectModel:
        try:
            return self._models[model_id]
        except KeyError:
            raise NotFoundError("model_id", model_id) from None

    @property
    def model_ids(self) -> list[str]:
        return list(self._models)

    def _sdf_bank(self):
        return self.device.bank()

    # -- scenes -------------------------------------------------------------------------------

    def add_scene(
        self,
        observation: Observation,
        *,
        delta: float | None = None,
        scoring_width: int | None = None,
        downsample_factor: int | None = None,
    ) -> str:
        """Register an observed scene for scoring; returns its handle.

        Args:
          observation: a validated depth observation (see observation.make_observation).
          delta: outlier threshold (m), default the scorer's.
          scoring_width: scoring image width in pixels (default 160), or
          downsample_factor: an explicit integer factor.
        """
        delta = self.config.delta if delta is None else float(delta)
        if not 0.0005 <= delta <= 0.05:
            raise InputError("delta", f"must be between 0.5 mm and 50 mm (in metres), got {delta!r}")
        factor = scoring_factor(observation.camera, scoring_width, downsample_factor)
        depth, cam = downsample(observation, factor)
        valid = depth > 0
        if not valid.any():
            raise InputError("depth", "no valid depth remains at the scoring resolution")
        z_min = float(depth[valid].min())
        tu, tv = cam.max_tan()
        rv = C.window_radius(delta, cam.fy, tv, z_min)
        ru = C.window_radius(delta, cam.fx, tu, z_min)
        exact = rv <= C.MAX_RADIUS and ru <= C.MAX_RADIUS
        radius = (min(rv, C.MAX_RADIUS), min(ru, C.MAX_RADIUS))
        pts = cam.backproject(depth).transpose(2, 0, 1).astype(np.float32)
        pts[:, ~valid] = 0
        arrays = {
            "points": to_device(np.pad(pts, ((0, 0), (PAD, PAD), (PAD, PAD)))),
            "valid": to_device(np.pad(valid, PAD)),
        }
        nrm, nok = observed_normals(pts, valid)
        normals = {
            "table": observed_table(
                arrays["points"], to_device(np.pad(nrm, ((0, 0), (PAD, PAD), (PAD, PAD)))), to_device(np.pad(nok, PAD)), None
            )
        }
        handle = f"scene-{next(self._ids)}"
        with self._lock:
            self._scenes[handle] = _Scene(handle, observation, cam, depth, delta, radius, exact, arrays, int(valid.sum()), normals)
        return handle

    def scene(self, handle: str) -> _Scene:
        try:
            return self._scenes[handle]
        except KeyError:
            raise NotFoundError("scene", handle) from None

    def drop_scene(self, handle: str) -> None:
        with self._lock:
            self._scenes.pop(handle, None)
            for k in [k for k, v in self._cands.items() if v["scene"] == handle]:
                del self._cands[k]
            for k in [k for k in self._memo if k[0] == handle]:
                self._memo_bytes -= self._memo.pop(k)[0].nbytes

    def scoring_camera(self, handle: str) -> Camera:
        return self.scene(handle).camera

    def scoring_depth(self, handle: str) -> np.ndarray:
        return self.scene(handle).depth

    # -- rendering ----------------------------------------------------------------------------

    def _params(self, sc: _Scene, clutter: bool) -> jnp.ndarray:
        return to_device(self._params_np(sc, clutter))

    def _params_np(self, sc: _Scene, clutter: bool) -> np.ndarray:
        c = sc.camera
        return np.array([sc.delta, self.config.occlusion_tol, 1.0 if clutter else 0.0, c.fx, c.fy, c.cx, c.cy], np.float32)

    def _context(self, sc: _Scene, st: dict, clutter: bool) -> Context:
        """The kernel context of candidates added to parent state ``st`` of scene ``sc``."""
        a = sc.arrays
        return Context(a["points"], a["valid"], st["depth"], st["residual"], self._params_np(sc, clutter), sc.radius, PAD)

    def _render_group(self, sc: _Scene, mid: str, poses: np.ndarray, roi_only: bool = False):
        """Render poses of one model (<= MAX_BATCH) into ROIs: (depth device (nb,h,w), origins, n).

        With ``roi_only`` only the pre-pass runs, growing the model's sticky ROI as needed.
        """
        dev = self._dev[mid]
        cam = sc.camera
        size = (cam.width, cam.height)
        n = len(poses)
        nb = R.batch_bucket(n)
        P = np.concatenate([poses, np.repeat(poses[:1], nb - n, 0)]) if nb > n else poses
        Pd = to_device(P.astype(np.float32))
        intr = to_device(R.intrinsics_array(cam))
        cls, bbox = R.prepass(dev["tris"], Pd, intr, size=size, closed=dev["closed"])
        margin = max(sc.radius)
        roi, origins, empty = R.roi_for(np.asarray(bbox), size, margin=margin, floor=sc.roi.get(mid, (0, 0)))
        sc.roi[mid] = roi  # sticky: later batches of this model reuse (at least) this ROI
        if roi_only:
            return None
        depth = R.rasterize(dev["tris"], dev["closed"], Pd, intr, size, roi, origins, np.asarray(cls))
        return depth, origins, Pd, n

    def _memo_get(self, sc: _Scene, pl: Placement):
        key = (sc.handle, pl.model_id, pl.pose)
        hit = self._memo.get(key)
        if hit is not None:
            self._memo.move_to_end(key)
            self.stats["memo_hits"] += 1
            return hit
        self.stats["memo_misses"] += 1
        self.model(pl.model_id)
        depth, origins, _, _ = self._render_group(sc, pl.model_id, pl.matrix[None].astype(np.float32))
        entry = (np.asarray(depth[0]), origins[0].copy())
        self._memo[key] = entry
        self._memo_bytes += entry[0].nbytes
        while self._memo_bytes > self.config.memo_bytes and len(self._memo) > 1:
            self._memo_bytes -= self._memo.popitem(last=False)[1][0].nbytes
        return entry

    def footprint(self, handle: str, placement: Placement) -> tuple[int, int, int, int] | None:
        """(r0, c0, r1, c1) half-open scoring-image box of the pixels a placement covers (None: none).

        A partial scene's depth changes, when this object is added, only inside this box."""
        d, origin = self._memo_get(self.scene(handle), placement)
        fin = np.isfinite(d)
        if not fin.any():
            return None
        return tuple(int(v) for v in _drawn_boxes(fin.any(1)[None], fin.any(0)[None], np.asarray(origin)[None])[0])

    def compose(self, handle: str, placements) -> np.ndarray:
        """(h, w) float32 scoring-resolution depth of a scene of placements (inf where empty)."""
        sc = self.scene(handle)
        out = np.full((sc.camera.height, sc.camera.width), np.inf, np.float32)
        for pl in placements:
            d, (r, c) = self._memo_get(sc, pl)
            hh, ww = d.shape
            np.minimum(out[r : r + hh, c : c + ww], d, out=out[r : r + hh, c : c + ww])
        return out

    # -- scoring ------------------------------------------------------------------------------

    def _parent_state(self, sc: _Scene, parent: list[Placement], need_residual: bool):
        key = tuple(parent)
        st = sc.parents.get(key)
        if st is None or (need_residual and st["residual"] is None):
            depth = self.compose(sc.handle, parent)
            st = {"depth": to_device(np.pad(depth, PAD, constant_values=np.inf)), "residual": None, "n_residual": 0}
            if need_residual:
                st["residual"], st["n_residual"] = self._residual_set(sc, parent, depth)
            sc.parents[key] = st
            while len(sc.parents) > 64:
                sc.parents.popitem(last=False)
        sc.parents.move_to_end(key)
        if st["residual"] is None or not need_residual:  # a cached residual set must not reach a call without one
            st = dict(st, residual=to_device(np.zeros(st["depth"].shape, bool)))
        return st

    def _residual_set(self, sc: _Scene, parent: list[Placement], depth: np.ndarray):
        """U: observed points outside every parent volume and unexplained by the parent render."""
        params = self._params(sc, False)
        _, obs_out = C.scene_masks(to_device(depth), sc.arrays, params, radius=sc.radius, pad=PAD)
        h, w = depth.shape
        pts = sc.arrays["points"][:, PAD : PAD + h, PAD : PAD + w]
        valid = sc.arrays["valid"][PAD : PAD + h, PAD : PAD + w]
        U = obs_out
        bank = self._sdf_bank()
        for pl in parent:
            inv = C.volume_mask(
                pts,
                valid,
                to_device(pl.matrix.astype(np.float32)),
                jnp.int32(self._dev[pl.model_id]["index"]),
                bank,
                jnp.float32(sc.delta),
            )
            U = U & ~inv
        return jnp.pad(U, PAD), int(U.sum())

    def _normalise_request(self, req: ScoreRequest):
        sc = self.scene(req.scene)
        poses = np.asarray(req.poses, dtype=np.float64)
        if poses.ndim == 2 and poses.shape == (4, 4):
            poses = poses[None]
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise InputError("poses", f"expected (B, 4, 4) camera-from-model transforms, got shape {poses.shape}")
        B = len(poses)
        if B > MAX_HYPOTHESES:
            raise InputError("poses", f"{B} hypotheses in one request is more than the limit of {MAX_HYPOTHESES}; split it")
        if not np.all(np.isfinite(poses)):
            raise InputError("poses", "contain NaN or infinity")
        Rm = poses[:, :3, :3]
        if B and (np.abs(np.einsum("bij,bkj->bik", Rm, Rm) - np.eye(3)).max() > 1e-3 or np.any(np.linalg.det(Rm) < 0)):
            raise InputError("poses", "the 3x3 part of every pose must be a rotation (orthonormal, det +1)")
        if B and np.abs(poses[:, 3] - [0, 0, 0, 1]).max() > 1e-6:
            raise InputError("poses", "the last row of every pose must be (0, 0, 0, 1)")
        ids = req.model_ids
        if isinstance(ids, str):
            ids = [ids] * B
        ids = [str(x) for x in ids]
        if len(ids) != B:
            raise InputError("model_ids", f"{len(ids)} model ids for {B} poses")
        for mid in set(ids):
            self.model(mid)
        parent = [p if isinstance(p, Placement) else Placement.of(*p) for p in req.parent]
        for p in parent:
            self.model(p.model_id)
        return sc, poses, ids, parent

    def score(self, req: ScoreRequest) -> ScoreResult:
        """Score every candidate of a request (see ScoreRequest)."""
        t0 = time.perf_counter()
        with self._lock:
            sc, poses, ids, parent = self._normalise_request(req)
            B = len(poses)
            st = self._parent_state(sc, parent, req.residual)
            ctx = self._context(sc, st, req.clutter)
            ids_arr = np.asarray(ids)
            parts, chunks = [], []
            for mid in dict.fromkeys(ids):
                idx = np.flatnonzero(ids_arr == mid)
                for s0 in range(0, len(idx), R.MAX_BATCH):
                    part = idx[s0 : s0 + R.MAX_BATCH]
                    depth, origins, Pd, n = self._render_group(sc, mid, poses[part].astype(np.float32))
                    nb = depth.shape[0]
                    org = np.concatenate([origins, np.repeat(origins[:1], nb - len(origins), 0)]) if nb > len(origins) else origins
                    parts.append(part)
                    chunks.append(Chunk(depth, np.asarray(org, np.int32), Pd, self._dev[mid]["index"], n, ctx))
        out = np.zeros((B, len(C.COUNTS)), np.int64)
        for part, res in zip(parts, self.device.counts(chunks)):  # outside the lock: other calls may share the device call
            out[part] = res
        counts = {k: out[:, i] for i, k in enumerate(C.COUNTS)}
        residual = (st["n_residual"] - counts["res_explained"]) if req.residual else None
        dt = time.perf_counter() - t0
        with self._lock:
            self.stats["hypotheses"] += B
            self.stats["requests"] += 1
        return ScoreResult(counts, residual, sc.n_observed, sc.exact, {"seconds": dt, "device_calls": len(chunks), "hypotheses": B})

    # -- candidate sets: render once, score against many parents -----------------------------

    def add_candidates(self, handle: str, model_id: str, poses) -> str:
        """Render poses of one model once and keep them on the device; returns a set handle.

        The search scores the same single-object placements against many partial scenes; a
        candidate set makes every such request a cost-kernel call, with no rendering.
        """
        with self._lock:
            sc = self.scene(handle)
            self.model(model_id)
            P = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
            self._normalise_request(ScoreRequest(handle, model_id, P))
            # First the ROI that every chunk needs (a cheap pre-pass), so that all share one ROI.
            for s0 in range(0, len(P), R.MAX_BATCH):
                self._render_group(sc, model_id, P[s0 : s0 + R.MAX_BATCH].astype(np.float32), roi_only=True)
            roi = sc.roi[model_id]
            depth, origins, boxes = self._render_all(sc, model_id, P)
            # Device arrays keep the render batches' padded length (a few distinct shapes, so the
            # gathers that read them compile a few times, not once per candidate set).
            Np = depth.shape[0]

            def padded(a):
                return np.concatenate([a, np.repeat(a[:1], Np - len(a), 0)])

            cid = f"cands-{next(self._ids)}"
            self._cands[cid] = {
                "scene": handle, "model": model_id, "depth": depth, "origins": to_device(padded(origins)),
                "origins_np": origins, "poses": to_device(padded(P).astype(np.float32)), "poses_np": P, "roi": roi, "n": len(P),
                "boxes_np": boxes,
            }  # fmt: skip
            return cid

    def _render_all(self, sc, model_id, P):
        """Render all poses with the (now fixed) sticky ROI: (Np, h, w) device depth (Np >= N, rows
        past N padding), (N, 2) origins and (N, 4) boxes of the drawn pixels (see _drawn_boxes)."""
        out_d, out_o, out_b = [], [], []
        for s0 in range(0, len(P), R.MAX_BATCH):
            depth, origins, _, n = self._render_group(sc, model_id, P[s0 : s0 + R.MAX_BATCH].astype(np.float32))
            rows, cols = R.drawn_extent(depth)
            out_b.append(_drawn_boxes(np.asarray(rows)[:n], np.asarray(cols)[:n], origins[:n]))
            out_d.append(depth)  # padded to its bucket; only the last batch can be short
            out_o.append(origins[:n])
        return join_rows(out_d), np.concatenate(out_o), np.concatenate(out_b)

    def candidates(self, cid: str) -> dict:
        """A candidate set's internals (device arrays included); see candidate_boxes and
        candidate_render for what a search needs of it."""
        try:
            return self._cands[cid]
        except KeyError:
            raise NotFoundError("candidates", cid) from None

    def candidate_boxes(self, cid: str) -> np.ndarray:
        """(N, 4) int64 half-open scoring-image boxes (r0, c0, r1, c1) each candidate covers."""
        return self.candidates(cid)["boxes_np"]

    def candidate_render(self, cid: str, index: int) -> tuple[np.ndarray, tuple[int, int]]:
        """((h, w) float32 depth, inf where empty; its (row, column) origin) of one candidate's
        memoised render, as the set was rendered (no rendering happens)."""
        c = self.candidates(cid)
        if not 0 <= int(index) < c["n"]:
            raise InputError("index", f"must be in [0, {c['n']}), got {index}")
        r, col = c["origins_np"][int(index)]
        return np.asarray(c["depth"][int(index)]), (int(r), int(col))

    def subset_candidates(self, cid: str, indices) -> str:
        """A new candidate set of rows ``indices`` (increasing, unique) of ``cid``, from its
        renders on the device (no rendering); ``cid`` itself is kept."""
        with self._lock:
            c = self.candidates(cid)
            idx = np.asarray(indices, np.int64).reshape(-1)
            if idx.size == 0 or idx.min() < 0 or idx.max() >= c["n"] or np.any(np.diff(idx) <= 0):
                raise InputError("indices", f"must be increasing unique candidate indices in [0, {c['n']})")
            nb = R.batch_bucket(len(idx))
            pad = np.concatenate([idx, np.repeat(idx[:1], nb - len(idx))])
            depth, origins, poses = (take_rows(c[k], pad) for k in ("depth", "origins", "poses"))
            new = f"cands-{next(self._ids)}"
            self._cands[new] = dict(
                c, depth=depth, origins=origins, poses=poses, origins_np=c["origins_np"][idx], poses_np=c["poses_np"][idx],
                boxes_np=c["boxes_np"][idx], n=len(idx),
            )  # fmt: skip
            return new

    def drop_candidates(self, cid: str) -> None:
        self._cands.pop(cid, None)

    def score_candidates(self, cid: str, parent=(), indices=None, *, clutter: bool = False, residual: bool = False) -> ScoreResult:
        """Score (a subset of) a candidate set against a parent scene; no rendering happens."""
        t0 = time.perf_counter()
        with self._lock:
            c = self.candidates(cid)
            sc = self.scene(c["scene"])
            parent = [p if isinstance(p, Placement) else Placement.of(*p) for p in parent]
            st = self._parent_state(sc, parent, residual)
            ctx = self._context(sc, st, clutter)
            N = c["n"]
            idx = np.arange(N) if indices is None else np.asarray(indices, np.int64)
            if idx.size and (idx.min() < 0 or idx.max() >= N):
                raise InputError("indices", f"candidate indices must be in [0, {N})")
            chunks = []
            for s0 in range(0, len(idx), R.MAX_BATCH):
                part = idx[s0 : s0 + R.MAX_BATCH]
                nb = R.batch_bucket(len(part))
                pad = np.concatenate([part, np.repeat(part[:1], nb - len(part))]) if nb > len(part) else part
                depth, poses = take_rows(c["depth"], pad), take_rows(c["poses"], pad)
                chunks.append(Chunk(depth, c["origins_np"][pad].astype(np.int32), poses, self._dev[c["model"]]["index"], len(part), ctx))
        out = np.zeros((len(idx), len(C.COUNTS)), np.int64)
        s0 = 0
        for res in self.device.counts(chunks):  # outside the lock: other calls may share the device call
            out[s0 : s0 + len(res)] = res
            s0 += len(res)
        counts = {k: out[:, i] for i, k in enumerate(C.COUNTS)}
        res = (st["n_residual"] - counts["res_explained"]) if residual else None
        with self._lock:
            self.stats["hypotheses"] += len(idx)
        return ScoreResult(
            counts, res, sc.n_observed, sc.exact,
            {"seconds": time.perf_counter() - t0, "device_calls": len(chunks), "hypotheses": len(idx)},
        )  # fmt: skip

    def refine_poses(
        self,
        handle: str,
        model_id: str,
        poses,
        centres,
        camera_from_table,
        *,
        max_dist: float,
        max_shift: float,
        max_turn: float,
        iterations: int = 8,
        samples: int = 400,
    ):
        """Batched planar ICP of a model's surface samples at many poses (see perch_jax.scoring.refine).

        Returns (N, 3) (dx, dy, dyaw) motions, (N,) correspondence counts and (N,) samples facing
        the camera.

        A pose with no correspondence where it starts never moves (its normal equations are the
        damping alone: a zero step) and ends with none, so one iteration over every pose finds
        those and only the others are iterated: the same motions and counts, for a fraction of
        the work where most grid poses miss the observed surface (58 % of YCB-V 2's grid,
        BENCHMARKS.md "Set-up time: where it goes").
        """
        from perch_jax.scoring.refine import icp_planar_points

        limits = to_device(np.array([max_dist, max_shift, max_turn, 1e-6], np.float32))
        centres = np.asarray(centres, np.float32)
        poses = np.asarray(poses, np.float32).reshape(-1, 4, 4)

        def icp(rows, n):
            c = centres[rows]
            return self._icp_batches(
                handle, model_id, poses[rows], camera_from_table, samples, 3,
                lambda pm, nm, P, pad, T, obs, intr, keep: icp_planar_points(
                    pm, nm, to_device(P[pad]), to_device(c[pad]), T, obs, intr, limits, iterations=n, pad=PAD, keep=keep
                ),
            )  # fmt: skip

        every = np.arange(len(poses))
        if iterations <= 1:
            return icp(every, iterations)
        motion, matches, facing = icp(every, 1)
        live = np.flatnonzero(matches > 0)
        if len(live):
            motion[live], matches[live], facing[live] = icp(live, iterations)
        return motion, matches, facing

    def refine_local_poses(
        self,
        handle: str,
        model_id: str,
        poses,
        camera_from_table,
        *,
        max_dist: float,
        max_shift: float,
        max_lift: float,
        max_turn: float,
        max_tilt: float,
        iterations: int = 8,
        samples: int = 400,
    ):
        """Batched local 6-DoF ICP of a model's surface samples at many poses (perch_jax.scoring.refine.icp_local_points).

        Returns (N, 6) (rx, ry, rz, tx, ty, tz) table-frame motions about each model origin, (N,)
        correspondence counts and (N,) samples facing the camera.
        """
        from perch_jax.scoring.refine import icp_local_points

        limits = to_device(np.array([max_dist, max_shift, max_lift, max_turn, max_tilt, 1e-6], np.float32))
        return self._icp_batches(
            handle, model_id, poses, camera_from_table, samples, 6,
            lambda pm, nm, P, pad, T, obs, intr, keep: icp_local_points(
                pm, nm, to_device(P[pad]), T, obs, intr, limits, iterations=iterations, pad=PAD, keep=keep
            ),
        )  # fmt: skip

    def _icp_batches(self, handle, model_id, poses, camera_from_table, samples: int, dof: int, run):
        """Run an ICP kernel over (N, 4, 4) poses in padded chunks of at most MAX_BATCH (bucketed
        sizes: few compiled shapes). Returns ((N, dof) motions, (N,) matches, (N,) facing).

        The kernels pair only the samples facing the camera: 0.40-0.60 of them over the real
        frames' grid poses (BENCHMARKS.md, "The set-up's ICP on the samples facing the camera").
        So each runs on the first FACING_KEEP of them per pose, and the poses with more are run
        again on all: every facing sample is paired, the same terms as the kernel on all samples,
        summed in another order (float32 rounding; ICP iterations can carry it further).
        """
        keep = max(1, math.ceil(FACING_KEEP * samples))
        with self._lock:
            sc = self.scene(handle)
            pm, nm = self._surface_samples(model_id, samples)
            intr = to_device(R.intrinsics_array(sc.camera))
            T = to_device(np.asarray(camera_from_table, np.float32))
            P = np.asarray(poses, np.float32).reshape(-1, 4, 4)
            N = len(P)
            motion = np.zeros((N, dof), np.float32)
            matches = np.zeros(N, np.int64)
            facing = np.zeros(N, np.int64)

            def batches(rows, k):
                for s0 in range(0, len(rows), R.MAX_BATCH):
                    idx = rows[s0 : s0 + R.MAX_BATCH]
                    nb = R.batch_bucket(len(idx))
                    pad = np.concatenate([idx, np.repeat(idx[:1], nb - len(idx))]) if nb > len(idx) else idx
                    mo, m, f = run(pm, nm, P, pad, T, sc.normals["table"], intr, k)
                    motion[idx] = np.asarray(mo)[: len(idx)]
                    matches[idx] = np.asarray(m)[: len(idx)]
                    facing[idx] = np.asarray(f)[: len(idx)]

            batches(np.arange(N), keep if keep < samples else None)
            batches(np.flatnonzero(facing > keep), None)
            return motion, matches, facing

    def _surface_samples(self, model_id: str, samples: int):
        """(N, 3) surface samples and their normals of a model, on the device (memoised)."""
        from perch_jax.geometry.volume import sample_surface

        key = (model_id, samples)
        if key not in self._samples:
            m = self.model(model_id)
            pts, face = sample_surface(m.mesh, samples, np.random.default_rng(0))
            self._samples[key] = (to_device(pts.astype(np.float32)), to_device(m.mesh.face_normals[face].astype(np.float32)))
        return self._samples[key]

    def evaluate(self, handle: str, placements) -> dict:
        """Full explanation cost of a complete scene (Eq. 3.1): J_o, J_r and their point sets' sizes."""
        with self._lock:
            sc = self.scene(handle)
            pls = [p if isinstance(p, Placement) else Placement.of(*p) for p in placements]
            for p in pls:
                self.model(p.model_id)
            depth = self.compose(handle, pls)
            ren_out, obs_out = C.scene_masks(to_device(depth), sc.arrays, self._params(sc, False), radius=sc.radius, pad=PAD)
            return {
                "j_r": int(ren_out.sum()),
                "j_o": int(obs_out.sum()),
                "n_rendered": int(np.isfinite(depth).sum()),
                "n_observed": sc.n_observed,
                "depth": depth,
            }
