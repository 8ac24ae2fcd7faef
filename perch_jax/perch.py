"""PERCH, C-PERCH and D2P: multi-object pose estimation as a search over scenes (thesis Ch. 3-5).

``estimate(observation, objects, config)`` runs the whole pipeline:

1. PERCH setup: find the table (RANSAC), keep the points standing on it, derive the x-y region.
2. Hypotheses: for every model, every resting pose x a grid of (x, y) cells near the observed
   points x yaws (fewer for symmetric objects). Each is rendered once (a scorer candidate set).
3. The Monotone Scene Generation Tree: a state is a set of placed objects; a successor adds one
   object that does not occlude the scene so far (R_{i-1} subset of R_i, Eq. 3.4). Successor
   costs come as one batch per expanded state: the memoised renders are composed with the
   parent by min and scored (Eq. 3.5; C-PERCH Eq. 4.2 with clutter), normalised (Sec. 4.5.3).
   Successors whose footprint collides with a placed object, or that would be hidden entirely
   behind placed objects, are pruned. Costs are lazy (Sec. 4.5.2): a successor carries the cost of
   its grid pose; when it is about to be expanded, its new object is refined by local ICP of its
   visible part (matches within half the grid step, Sec. 3.6.2), re-rendered and re-scored, and
   the better of the two poses is kept.
4. Focal-MHA* (Improved MHA*, Alg. 8) with the zero anchor heuristic and the inadmissible
   h_depth and h_overlap (Sec. 3.4.2), plus one heuristic per detection for D2P (Eq. 5.1), finds a
   goal (all K objects placed) whose cost is within w of the best explanation over the grid
   hypotheses, or the best one found when the time limit is hit (if none, a scene completed
   depth first from the root).

C-PERCH's pose uncertainty (Eq. 4.7) comes from sweeping alpha: each distinct solution becomes a
pose particle weighted by the prior mass of the alphas that produced it.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter

import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from perch_jax.errors import InputError
from perch_jax.icp import ObservedCloud, apply_3dof, icp_3dof
from perch_jax.models import ObjectModel
from perch_jax.observation import Observation
from perch_jax.plane import Preprocessed, estimate_table, preprocess
from perch_jax.scorer import Placement, Scorer, ScoreRequest
from perch_jax.search import Limits, Successors, improved_mha_star
from perch_jax.table import check_rigid, table_poses

METHODS = ("perch", "cperch", "d2p", "greedy", "bficp")
HULL_VERTICES = 24


@dataclasses.dataclass
class Detection:
    """A 2-D detection for D2P: a model id, a box (x0, y0, x1, y1) in full-resolution pixels, a confidence."""

    label: str
    box: tuple[float, float, float, float]
    confidence: float = 1.0


def _detection(d) -> Detection:
    if isinstance(d, Detection):
        det = d
    else:
        try:
            det = Detection(str(d["label"]), tuple(float(v) for v in d["box"]), float(d.get("confidence", 1.0)))
        except (KeyError, TypeError, ValueError, AttributeError):
            raise InputError("detections", f"expected {{label, box: [x0, y0, x1, y1], confidence}}, got {d!r}") from None
    if len(det.box) != 4 or not all(math.isfinite(v) for v in det.box) or not (det.box[0] < det.box[2] and det.box[1] < det.box[3]):
        raise InputError("detections.box", f"expected [x0, y0, x1, y1] with x0 < x1 and y0 < y1, got {det.box}")
    if not 0 <= det.confidence <= 1:
        raise InputError("detections.confidence", f"must be in [0, 1], got {det.confidence}")
    return det


@dataclasses.dataclass
class EstimatorConfig:
    """Estimator settings (defaults follow the thesis where it gives them).

    method: "perch", "cperch" (clutter mode), "d2p" (PERCH guided by ``detections``), and the
    baselines "greedy" (best single-object pose per object) and "bficp" (brute-force ICP without
    rendering, Sec. 3.6.3).
    w: suboptimality bound of Focal-MHA*. grid_step: x-y discretisation (m); yaw_step_deg: yaw
    discretisation; delta: outlier threshold (m); alpha: C-PERCH clutter penalty; alpha_sweep:
    alphas for pose uncertainty (C-PERCH); normalize: Sec. 4.5.3 costs; icp: refine placements;
    time_limit: seconds for the search (the best scene found so far is returned); clutter: for
    "d2p", search in C-PERCH mode; max_edge_cost: successors dearer than this (at their grid pose,
    before refinement) are dropped; null_cost: the cost of declaring an object not found (with
    normalised costs, 1.0 is the cost of an object placed where nothing was observed);
    min_support: a hypothesis is kept when at least this fraction of its camera-facing surface
    samples found an observed surface point within half a grid step after refinement.
    """

    method: str = "cperch"
    w: float = 2.0
    grid_step: float = 0.04
    yaw_step_deg: float = 22.5
    delta: float = 0.005
    alpha: float = 0.5
    alpha_sweep: tuple[float, ...] | None = None
    normalize: bool = True
    icp: bool = True
    icp_iterations: int = 15
    time_limit: float | None = 30.0
    max_expansions: int | None = None
    scoring_width: int = 160
    occlusion_tolerance: float = 0.05
    min_visible: float = 0.05
    collision_tolerance: float = 0.006
    detections: list | None = None
    detection_threshold: float = 0.2
    detection_radius: float = 0.05
    clutter: bool = True
    max_hypotheses: int = 60000
    max_edge_cost: float = 1.5
    null_cost: float = 1.0
    min_support: float = 0.05

    def validate(self) -> None:
        if self.method not in METHODS:
            raise InputError("method", f"must be one of {METHODS}, got {self.method!r}")
        if not self.w >= 1:
            raise InputError("w", f"must be >= 1, got {self.w}")
        if not 0.002 <= self.grid_step <= 0.2:
            raise InputError("grid_step", f"must be between 2 mm and 20 cm (in metres), got {self.grid_step}")
        if not 1 <= self.yaw_step_deg <= 180:
            raise InputError("yaw_step_deg", f"must be between 1 and 180 degrees, got {self.yaw_step_deg}")
        if self.alpha < 0:
            raise InputError("alpha", "must be >= 0")
        if self.time_limit is not None and self.time_limit <= 0:
            raise InputError("time_limit", "must be positive")
        if self.method == "d2p" and not self.detections:
            raise InputError("detections", "D2P needs detections (label, box, confidence)")

    @property
    def clutter_mode(self) -> bool:
        return self.method == "cperch" or (self.method in ("d2p", "greedy", "bficp") and self.clutter)


@dataclasses.dataclass
class ObjectEstimate:
    """One estimated object."""

    model: str
    pose: np.ndarray  # (4, 4) camera-from-model, metres
    pose_table: np.ndarray  # (4, 4) table-from-model
    rest: int
    x: float
    y: float
    yaw: float
    cost: float  # its edge cost
    terms: dict  # the counts behind it (j_r, j_o, n_r, n_o, n_clutter, ...)
    refined: bool

    def to_dict(self) -> dict:
        return {
            "model": self.model,
            "pose": self.pose.tolist(),
            "pose_table": self.pose_table.tolist(),
            "rest": self.rest,
            "x": self.x,
            "y": self.y,
            "yaw": self.yaw,
            "cost": self.cost,
            "terms": {k: int(v) if isinstance(v, (int, np.integer)) else v for k, v in self.terms.items()},
            "refined": self.refined,
        }


@dataclasses.dataclass
class Result:
    """What ``estimate`` returns.

    status: "solved" (within the bound), "time_limit"/"expansion_limit" (best found so far), or
    "fallback" (the search found no complete scene in time: one completed depth first, see
    ``Perch.dive``, is returned).
    bound: proven factor cost <= bound * best cost over the grid hypotheses (inf when unknown).
    """

    objects: list[ObjectEstimate]
    cost: float
    bound: float
    status: str
    method: str
    camera_from_table: np.ndarray
    explanation: dict  # Eq. 3.1 on the final scene: j_o, j_r, n_observed, n_rendered
    depth: np.ndarray  # (h, w) reconstructed scoring-resolution depth (0 where empty)
    observed: np.ndarray  # (h, w) the scored observation (object points only)
    stats: dict
    particles: list = dataclasses.field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "status": self.status,
            "method": self.method,
            "cost": self.cost,
            "bound": self.bound,
            "objects": [o.to_dict() for o in self.objects],
            "camera_from_table": self.camera_from_table.tolist(),
            "explanation": {k: v for k, v in self.explanation.items() if k != "depth"},
            "stats": self.stats,
            "particles": [
                {"weight": p["weight"], "alphas": p["alphas"], "objects": [o.to_dict() for o in p["objects"]]} for p in self.particles
            ],
        }


class _State:
    """A set of placed candidates (order kept for display; equality is set equality)."""

    __slots__ = ("gids", "key")

    def __init__(self, gids: tuple):
        self.gids = gids
        self.key = frozenset(gids)

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return self.key == other.key

    def __len__(self):
        return len(self.gids)

    def __repr__(self):
        return f"State{self.gids}"


@dataclasses.dataclass
class _Batch:
    """One expansion's scores: the placements scored against, and per model (N,) arrays of the
    count terms, edge costs, residuals (PERCH's last level, else None) and collision flags, and
    the cost of its "not found" placement."""

    placements: tuple
    counts: dict
    cost: dict
    residual: dict
    colliding: dict
    null: dict


def _scatter(values: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    """(n,) values at idx (an increasing subset), zeros elsewhere."""
    if len(idx) == n:
        return np.asarray(values)
    out = np.zeros(n, np.asarray(values).dtype)
    out[idx] = values
    return out


def _yaw_period(model: ObjectModel, rest_T: np.ndarray, tol: float = 0.002) -> float:
    """The declared symmetry's yaw period in a resting pose, if it holds about the model origin.

    A symmetry is declared about an axis through the model origin; many meshes are not centred
    on their symmetry axis (YCB-Video's sugar box is off by 6 mm), and then turning by the period
    about the origin moves the object. Such a period is not used (all yaws are searched): the
    surface turned by the period must lie within ``tol`` (95th percentile) of the original.
    Continuous symmetry (one yaw) is kept: an off-centre axis is then only a shift, which the
    x-y grid and ICP absorb.
    """
    period = model.symmetry.yaw_period(rest_T[:3, :3])
    if not 0 < period < 2 * math.pi - 1e-9:
        return period
    from perch_jax.volume import _sample_surface

    pts, _ = _sample_surface(model.mesh, 2000, np.random.default_rng(0))
    p = pts @ rest_T[:3, :3].T
    c, sn = math.cos(period), math.sin(period)
    q = p @ np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]]).T
    d, _ = cKDTree(p).query(q)
    return period if float(np.percentile(d, 95)) <= tol else 2 * math.pi


def _hulls(model: ObjectModel, rest_T: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """(len(yaws), HULL_VERTICES, 2) footprint polygons (table x-y, model origin at 0)."""
    v = model.mesh.vertices @ rest_T[:3, :3].T + rest_T[:3, 3]
    xy = v[:, :2]
    h = xy[ConvexHull(xy).vertices]
    if len(h) > HULL_VERTICES:
        h = h[np.linspace(0, len(h) - 1, HULL_VERTICES).round().astype(int)]
    h = np.concatenate([h, np.repeat(h[-1:], HULL_VERTICES - len(h), 0)])
    out = []
    for a in yaws:
        c, s = math.cos(a), math.sin(a)
        out.append(h @ np.array([[c, -s], [s, c]]).T)
    return np.stack(out)


def _overlaps(polys: np.ndarray, other: np.ndarray, tol: float) -> np.ndarray:
    """(N,) whether each convex polygon in (N, V, 2) overlaps ``other`` (V2, 2) by more than tol."""

    def normals(p):
        e = np.roll(p, -1, axis=-2) - p
        return np.stack([-e[..., 1], e[..., 0]], -1)

    na = normals(polys)  # (N, V, 2)
    nb = normals(other)  # (V2, 2)
    la = np.linalg.norm(na, axis=-1, keepdims=True)
    lb = np.linalg.norm(nb, axis=-1, keepdims=True)
    na = na / np.maximum(la, 1e-12)
    nb = nb / np.maximum(lb, 1e-12)
    # axes of each polygon: project both polygons, look for a gap wider than -tol (overlap < tol)
    # (broadcast products, not einsum: these are tiny contractions that einsum runs slowly)
    pa = polys[..., 0][:, :, None] * na[..., 0][:, None, :] + polys[..., 1][:, :, None] * na[..., 1][:, None, :]  # (N, V, V axes)
    pb = other[:, 0][None, :, None] * na[..., 0][:, None, :] + other[:, 1][None, :, None] * na[..., 1][:, None, :]  # (N, V2, V axes)
    sep_a = (pa.max(1) < pb.min(1) + tol) | (pb.max(1) < pa.min(1) + tol)
    sep_a &= la[..., 0] > 1e-12
    qa = polys @ nb.T  # (N, V, V2 axes)
    qb = other @ nb.T  # (V2, V2 axes)
    sep_b = (qa.max(1) < qb.min(0) + tol) | (qb.max(0) < qa.min(1) + tol)
    sep_b &= (lb[:, 0] > 1e-12)[None, :]
    return ~(sep_a.any(1) | sep_b.any(1))


def _colliding(hulls: np.ndarray, centres: np.ndarray, radii: np.ndarray, polys: list, tol: float) -> np.ndarray:
    """(N,) whether each footprint in (N, V, 2) overlaps any of ``polys`` by more than tol.

    A bounding-disc test first: only the few footprints near a placed object get the exact test.
    """
    out = np.zeros(len(hulls), bool)
    for poly in polys:
        pc = poly.mean(0)
        pr = float(np.linalg.norm(poly - pc, axis=1).max())
        near = np.flatnonzero(np.linalg.norm(centres - pc, axis=1) < radii + pr - tol)
        if near.size:
            out[near] |= _overlaps(hulls[near], poly, tol)
    return out


class Perch:
    """One estimation problem: scene, models, hypotheses and the search over them."""

    def __init__(
        self,
        observation: Observation,
        objects,
        config: EstimatorConfig,
        *,
        camera_from_table=None,
        mask=None,
        bounds=None,
        scorer=None,
        progress=None,
    ):
        config.validate()
        self.cfg = config
        self.say = progress or (lambda s: None)
        self.t0 = time.perf_counter()
        self.models: list[ObjectModel] = list(objects)
        if not self.models:
            raise InputError("objects", "give at least one object model")
        for m in self.models:
            if not isinstance(m, ObjectModel):
                raise InputError("objects", f"expected ObjectModel instances, got {type(m).__name__}")
        self.counts = Counter(m.name for m in self.models)
        self.unique = {m.name: m for m in self.models}
        self.K = len(self.models)
        # 1. PERCH setup
        table = None
        if camera_from_table is not None:
            T = check_rigid(camera_from_table, "camera_from_table")
            from perch_jax.plane import Table

            n = T[:3, 2]
            table = Table(n, -float(n @ T[:3, 3]), T, np.zeros(observation.depth.shape, bool), np.zeros((0, 2)), 0.0)
        else:
            table = estimate_table(observation)
        self.pre: Preprocessed = preprocess(observation, table, mask=mask, bounds=bounds)
        self.T_ct = self.pre.table.camera_from_table
        self.T_tc = np.linalg.inv(self.T_ct)
        self.say(
            f"table found; {int(self.pre.objects.sum())} object points; region x {self.pre.region[0]:.2f}..{self.pre.region[1]:.2f} m, y {self.pre.region[2]:.2f}..{self.pre.region[3]:.2f} m"
        )
        # 2. scorer scene (object points only) and hypotheses
        self.scorer = scorer or Scorer()
        for m in self.unique.values():
            self.scorer.add_model(m)
        self.scene = self.scorer.add_scene(self.pre.observation, delta=config.delta, scoring_width=config.scoring_width)
        sc = self.scorer.scene(self.scene)
        self.cam = sc.camera
        self.n_obs = sc.n_observed
        pts = self.cam.backproject(sc.depth)[sc.depth > 0]
        self.cloud = ObservedCloud(self._to_table(pts))
        self._build_candidates()
        self.batches: dict = {}  # parent key -> _Batch of its expansion
        self.reuse = True  # reuse counts of earlier expansions where they cannot have changed (exact)
        self.null_cost: dict = {}  # (parent key, model) -> cost of its "not found" placement
        # alpha -> its (refined, terms): (parent key, gid) -> refined table pose, and -> counts of
        # refined placements. A refinement is kept if it is cheaper at that alpha, so each alpha
        # of a sweep has its own; use_alpha makes one current as self.refined / self.terms.
        self._by_alpha: dict = {}
        self.use_alpha(config.alpha)
        self.hypotheses_scored = 0
        self.not_found: list[str] = []

    # -- geometry helpers ------------------------------------------------------------------

    def _to_table(self, pts_cam: np.ndarray) -> np.ndarray:
        return pts_cam @ self.T_tc[:3, :3].T + self.T_tc[:3, 3]

    def _build_candidates(self):
        cfg = self.cfg
        x0, x1, y0, y1 = self.pre.region
        xs = np.arange(x0, x1 + 1e-9, cfg.grid_step)
        ys = np.arange(y0, y1 + 1e-9, cfg.grid_step)
        GX, GY = np.meshgrid(xs, ys, indexing="ij")
        cells = np.stack([GX.reshape(-1), GY.reshape(-1)], 1)
        tree = cKDTree(self.cloud.points[:, :2])
        self.cand = {}
        self.gid_of: list[tuple[str, int]] = []
        total = 0
        for name, m in self.unique.items():
            rests, X, Y, A, hulls = [], [], [], [], []
            for k, T in enumerate(m.resting.transforms):
                period = _yaw_period(m, T)
                yaws = np.array([0.0]) if period == 0 else np.arange(0, period - 1e-9, math.radians(cfg.yaw_step_deg))
                fp = _hulls(m, T, np.array([0.0]))[0]
                radius = float(np.linalg.norm(fp, axis=1).max())
                # cells whose footprint disc holds observed points
                near = np.array([len(r) > 0 for r in tree.query_ball_point(cells, radius)])
                c = cells[near]
                H = _hulls(m, T, yaws)  # (Y, V, 2)
                for iy, a in enumerate(yaws):
                    rests.append(np.full(len(c), k))
                    X.append(c[:, 0])
                    Y.append(c[:, 1])
                    A.append(np.full(len(c), a))
                    hulls.append(H[iy][None] + c[:, None, :])
            rests, X, Y, A = (np.concatenate(v) if v else np.zeros(0) for v in (rests, X, Y, A))
            if len(X) == 0:
                raise InputError("objects", f"no hypothesis of {name} fits the observed points")
            Tt = table_poses(m.resting.transforms, rests.astype(int), X, Y, A)
            hulls = np.concatenate(hulls)
            if cfg.icp:
                # Refine every grid hypothesis against the observation (Sec. 3.6.2), batched; drop
                # those that found no observed surface to lock onto; keep one of each group that
                # converged to the same place; then render the survivors.
                motion, matches, facing = self.scorer.refine_poses(
                    self.scene, name, self.T_ct @ Tt, np.stack([X, Y], 1), self.T_ct,
                    max_dist=cfg.grid_step / 2, max_shift=cfg.grid_step / 2, max_turn=math.radians(cfg.yaw_step_deg) / 2,
                    iterations=cfg.icp_iterations,
                )  # fmt: skip
                alive = matches >= np.maximum(8, cfg.min_support * facing)
                rests, X, Y, A, hulls, motion, matches = (v[alive] for v in (rests, X, Y, A, hulls, motion, matches))
                moved = matches >= 10
                dx, dy, dth = (np.where(moved, motion[:, k], 0.0) for k in range(3))
                X, Y, A = X + dx, Y + dy, A + dth
                cs, sn = np.cos(dth), np.sin(dth)
                rel = hulls - np.stack([X - dx, Y - dy], 1)[:, None, :]
                hulls = (
                    np.stack(
                        [cs[:, None] * rel[..., 0] - sn[:, None] * rel[..., 1], sn[:, None] * rel[..., 0] + cs[:, None] * rel[..., 1]], -1
                    )
                    + np.stack([X, Y], 1)[:, None, :]
                )
                key = np.stack(
                    [rests, np.round(X / 0.01), np.round(Y / 0.01), np.round((A % (2 * np.pi)) / (math.radians(cfg.yaw_step_deg) / 4))], 1
                )
                # of each group, keep the hypothesis with the most correspondences (the best fit)
                by_fit = np.argsort(-matches, kind="stable")
                _, first = np.unique(key[by_fit], axis=0, return_index=True)
                first = np.sort(by_fit[first])
                rests, X, Y, A, hulls = rests[first], X[first], Y[first], A[first], hulls[first]
                Tt = table_poses(m.resting.transforms, rests.astype(int), X, Y, A)
            if len(X) == 0:
                raise InputError("objects", f"no hypothesis of {name} fits the observed points")
            cid = self.scorer.add_candidates(self.scene, name, self.T_ct @ Tt)
            Tc = self.T_ct @ Tt
            base = len(self.gid_of)
            self.gid_of += [(name, i) for i in range(len(X))]
            hc = hulls.mean(1)
            self.cand[name] = {
                "cid": cid, "rest": rests.astype(int), "x": X, "y": Y, "yaw": A, "table": Tt, "camera": Tc,
                "hulls": hulls, "hull_centre": hc, "hull_radius": np.linalg.norm(hulls - hc[:, None], axis=-1).max(1),
                "base": base, "n": len(X),
            }  # fmt: skip
            total += len(X)
        if total > cfg.max_hypotheses:
            raise InputError(
                "grid_step", f"{total} hypotheses exceed max_hypotheses={cfg.max_hypotheses}; use a coarser grid or a smaller region"
            )
        self.n_hypotheses = total
        # One "not found" placement per model: the search can always complete a scene, an object
        # that fits nowhere costing as much as the worst placement allowed.
        self.null_gid = {}
        for name in self.unique:
            self.null_gid[name] = len(self.gid_of)
            self.gid_of.append((name, -1))
        per_model = ", ".join(f"{n}: {c['n']}" for n, c in self.cand.items())
        self.say(f"{total} hypotheses rendered ({per_model}) [{time.perf_counter() - self.t0:.1f} s]")

    # -- states ----------------------------------------------------------------------------

    def placement(self, parent_key: frozenset, gid: int) -> tuple[str, np.ndarray, np.ndarray, bool]:
        """(model, camera pose, table pose, refined?) of candidate gid added to parent_key (poses
        None for a "not found" placement)."""
        name, i = self.gid_of[gid]
        if i < 0:
            return name, None, None, False
        r = self.refined.get((parent_key, gid))
        if r is not None:
            return name, self.T_ct @ r, r, True
        c = self.cand[name]
        return name, c["camera"][i], c["table"][i], False

    def placements(self, state: _State) -> list[Placement]:
        out, prefix = [], []
        for gid in state.gids:
            name, P, _, _ = self.placement(frozenset(prefix), gid)
            if P is not None:
                out.append(Placement.of(name, P))
            prefix.append(gid)
        return out

    def remaining(self, state: _State) -> Counter:
        have = Counter(self.gid_of[g][0] for g in state.gids)
        return self.counts - have

    def edge_costs(self, counts: dict, residual, n_visible_fraction=None) -> np.ndarray:
        cfg = self.cfg
        jr = counts["j_r"].astype(float)
        jo = counts["j_o"].astype(float)
        if cfg.normalize:
            c = jr / np.maximum(counts["n_r"], 1) + jo / np.maximum(counts["n_o"], 1)
        else:
            c = jr + jo
        if self.cfg.clutter_mode:
            cl = counts["n_clutter"].astype(float)
            c = c + self.alpha * (cl / np.maximum(counts["n_visible"], 1) if cfg.normalize else cl)
        if residual is not None:
            res = np.asarray(residual, float)
            c = c + (res / max(self.n_obs / self.K, 1.0) if cfg.normalize else res)
        return c

    def _footprints(self, state: _State) -> list[np.ndarray]:
        out, prefix = [], []
        for gid in state.gids:
            name, i = self.gid_of[gid]
            if i < 0:
                prefix.append(gid)
                continue
            r = self.refined.get((frozenset(prefix), gid))
            c = self.cand[name]
            if r is None:
                out.append(c["hulls"][i])
            else:
                # the refined pose moved the hull: recompute from the grid hull with the ICP motion
                dx, dy = r[0, 3] - c["x"][i], r[1, 3] - c["y"][i]
                dyaw = math.atan2(r[1, 0], r[0, 0]) - math.atan2(c["table"][i][1, 0], c["table"][i][0, 0])
                cs, sn = math.cos(dyaw), math.sin(dyaw)
                h = c["hulls"][i] - [c["x"][i], c["y"][i]]
                out.append(h @ np.array([[cs, -sn], [sn, cs]]).T + [c["x"][i] + dx, c["y"][i] + dy])
            prefix.append(gid)
        return out

    # -- the search problem ----------------------------------------------------------------

    @property
    def start(self):
        return _State(())

    def is_goal(self, s: _State) -> bool:
        return len(s) == self.K

    def successors(self, s: _State) -> Successors:
        cfg = self.cfg
        parent = self.placements(s)
        last = len(s) == self.K - 1
        residual = last and not cfg.clutter_mode
        placed = tuple(parent)
        same, prev, box, poly = self._reusable(s, placed, residual)
        polys = None  # footprints of the placed objects, when a model needs them
        children, costs = [], []
        batch = _Batch(placed, {}, {}, {}, {}, {})
        for name, n_left in self.remaining(s).items():
            if n_left <= 0:
                continue
            c = self.cand[name]
            seen = same is not None and name in same.counts
            if seen:
                # this very partial scene was scored before (for another alpha): counts hold
                k, rr, coll = same.counts[name], same.residual[name], same.colliding[name]
            elif prev is not None and name in prev.counts:
                k, rr, coll = self._update_counts(c, prev, name, parent, box, poly)
            else:
                # footprints colliding with a placed object are pruned before they are scored
                polys = self._footprints(s) if polys is None else polys
                coll = _colliding(c["hulls"], c["hull_centre"], c["hull_radius"], polys, cfg.collision_tolerance)
                free = np.flatnonzero(~coll)
                idx = free if len(free) else np.zeros(1, np.int64)  # one scored all the same: the residual of the null
                res = self.scorer.score_candidates(
                    c["cid"], parent, None if len(idx) == c["n"] else idx, clutter=cfg.clutter_mode, residual=residual
                )
                self.hypotheses_scored += len(res)
                k = {kk: _scatter(v, idx, c["n"]) for kk, v in res.counts.items()}
                rr = _scatter(res.residual, idx, c["n"]) if residual else None
            cost = self.edge_costs(k, rr)
            keep = ~coll
            keep &= k["n_visible"] >= np.maximum(8, cfg.min_visible * k["n_drawn"])
            keep &= k["n_occluding"] <= np.maximum(3, cfg.occlusion_tolerance * k["n_visible"])
            keep &= cost - (self.residual_part(rr) if residual else 0) <= cfg.max_edge_cost
            batch.counts[name], batch.cost[name], batch.residual[name], batch.colliding[name] = k, cost, rr, coll
            base = c["base"]
            for i in np.flatnonzero(keep).tolist():
                children.append(_State(s.gids + (base + i,)))
                costs.append(float(cost[i]))
            # "not found": explains nothing (and, last, leaves the parent's residual set unexplained)
            if seen:
                null = same.null[name]
            else:
                null = cfg.null_cost
                if residual:
                    null += float(self.residual_part(res.residual[:1] + res.counts["res_explained"][:1])[0])
            batch.null[name] = null
            children.append(_State(s.gids + (self.null_gid[name],)))
            costs.append(null)
            self.null_cost[(s.key, name)] = null
        self.batches[s.key] = batch
        lazy = [cfg.icp and self.gid_of[ch.gids[-1]][1] >= 0 for ch in children]
        return Successors(children, costs, lazy=lazy)

    def _reusable(self, s: _State, placed: tuple, residual: bool):
        """What earlier expansions give this one (Sec. 4.5 memoisation, exact):

        - ``same``: the batch of this very partial scene (same placements), from an earlier alpha;
        - ``prev``: the batch of its parent (s without its last object o). Adding o changes the
          parent depth only inside o's image box, and the counts read the parent depth only where
          the candidate is drawn (cost.edge_counts), so a candidate drawn outside that box has the
          counts it had there; ``box`` is that box (None if o covers nothing or was "not found")
          and ``poly`` o's footprint (None for "not found"), for the collision update.
        Residual counts (PERCH's last level) depend on the whole scene and are never reused.
        """
        if not self.reuse:
            return None, None, None, None
        same = self.batches.get(s.key)
        if same is not None and same.placements == placed:
            return same, None, None, None
        if residual or not s.gids:
            return None, None, None, None
        pkey = frozenset(s.gids[:-1])
        prev = self.batches.get(pkey)
        name, P, _, _ = self.placement(pkey, s.gids[-1])
        expected = placed if P is None else placed[:-1]
        if prev is None or prev.placements != expected:
            return None, None, None, None
        if P is None:
            return None, prev, None, None
        return None, prev, self.scorer.footprint(self.scene, placed[-1]), self._footprints(s)[-1]

    def _update_counts(self, c: dict, prev: _Batch, name: str, parent: list, box, poly):
        """Counts of model c's candidates given parent = prev's scene + one object (box, poly)."""
        cfg = self.cfg
        coll = prev.colliding[name]
        if poly is not None:
            coll = coll | _colliding(c["hulls"], c["hull_centre"], c["hull_radius"], [poly], cfg.collision_tolerance)
        k = prev.counts[name]
        if box is not None:
            # outside residual mode the counts read the parent depth only where the candidate is drawn
            b = self.scorer.candidates(c["cid"])["boxes_np"]
            hit = (b[:, 0] < box[2]) & (b[:, 2] > box[0]) & (b[:, 1] < box[3]) & (b[:, 3] > box[1]) & ~coll
            stale = np.flatnonzero(hit)
            if stale.size:
                res = self.scorer.score_candidates(c["cid"], parent, stale, clutter=cfg.clutter_mode)
                self.hypotheses_scored += len(res)
                k = {kk: v.copy() for kk, v in k.items()}
                for kk, v in res.counts.items():
                    k[kk][stale] = v
        return k, None, coll

    def residual_part(self, residual) -> np.ndarray:
        res = np.asarray(residual, float)
        return res / max(self.n_obs / self.K, 1.0) if self.cfg.normalize else res

    def batch_terms(self, parent_key: frozenset, gid: int) -> tuple[dict, float]:
        """(counts, grid cost) of candidate gid when its parent was expanded."""
        name, i = self.gid_of[gid]
        if i < 0:
            return {}, self.null_cost.get((parent_key, name), self.cfg.null_cost)
        b = self.batches[parent_key]
        k, cost, res = b.counts[name], b.cost[name], b.residual[name]
        t = {kk: int(v[i]) for kk, v in k.items()}
        if res is not None:
            t["residual"] = int(res[i])
        return t, float(cost[i])

    def evaluate(self, parent: _State, child: _State) -> float:
        """The lazy edge's true cost: ICP-refine the new object, re-render, re-score; keep the better."""
        gid = child.gids[-1]
        _, grid = self.batch_terms(parent.key, gid)
        name, i = self.gid_of[gid]
        c = self.cand[name]
        pl = self.placements(parent)
        # visible points of the candidate given the parent: memoised render vs the parent depth
        cd = self.scorer.candidates(c["cid"])
        D = np.asarray(cd["depth"][i])
        r0, c0 = cd["origins_np"][i]
        h, w = D.shape
        Dp = self.scorer.compose(self.scene, pl)[r0 : r0 + h, c0 : c0 + w]
        vis = np.isfinite(D) & (D < Dp)
        if vis.sum() < 10:
            return grid
        rays = self.cam.rays()[r0 : r0 + h, c0 : c0 + w]
        pts = self._to_table(rays[vis] * D[vis][:, None])
        T0 = c["table"][i]
        dx, dy, dyaw, rms, m = icp_3dof(pts, self.cloud, T0[:2, 3], self.cfg.grid_step / 2, iterations=self.cfg.icp_iterations)
        if m == 0 or (abs(dx) < 1e-4 and abs(dy) < 1e-4 and abs(dyaw) < 1e-4):
            return grid
        T1 = apply_3dof(T0, dx, dy, dyaw)
        last = len(child) == self.K
        residual = last and not self.cfg.clutter_mode
        res = self.scorer.score(
            ScoreRequest(self.scene, name, (self.T_ct @ T1)[None], parent=pl, clutter=self.cfg.clutter_mode, residual=residual)
        )
        self.hypotheses_scored += 1
        k = res.counts
        if k["n_occluding"][0] > max(3, self.cfg.occlusion_tolerance * k["n_visible"][0]):
            return grid
        cost = float(self.edge_costs(k, res.residual if residual else None)[0])
        if cost < grid:
            self.refined[(parent.key, gid)] = T1
            self.terms[(parent.key, gid)] = {kk: int(v[0]) for kk, v in k.items()} | (
                {"residual": int(res.residual[0])} if residual else {}
            )
            return cost
        return grid

    # heuristics (Sec. 3.4.2, Eq. 5.1)

    def h_depth(self, s: _State) -> float:
        return float(self.K - len(s))

    def h_overlap(self, s: _State) -> float:
        got, prefix = 0, []
        for gid in s.gids:
            key = frozenset(prefix)
            t = self.terms.get((key, gid))
            if t is None and key in self.batches:
                t = self.batch_terms(key, gid)[0]
            got += t.get("n_o", 0) if t else 0
            prefix.append(gid)
        return max(0.0, 1.0 - got / max(self.n_obs, 1))

    def detection_heuristics(self) -> list:
        cfg = self.cfg
        out = []
        if not cfg.detections:
            return out
        full = self.pre.observation
        P = full.camera.backproject(full.depth)
        valid = full.depth > 0
        for d in cfg.detections:
            det = _detection(d)
            if det.confidence < cfg.detection_threshold:
                continue
            if det.label not in self.unique:
                raise InputError("detections.label", f"unknown model {det.label!r}")
            x0, y0, x1, y1 = (int(round(v)) for v in det.box)
            box = np.zeros_like(valid)
            box[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = True
            sel = valid & box
            if sel.sum() < 5:
                continue
            centre = self._to_table(P[sel]).mean(0)[:2]  # projected onto the support plane

            def h(s, label=det.label, p=centre):
                if not s.gids:
                    return math.inf
                name, i = self.gid_of[s.gids[-1]]
                if name != label or i < 0:
                    return math.inf
                c = self.cand[name]
                dist = abs(c["x"][i] - p[0]) + abs(c["y"][i] - p[1])  # the 1-norm, as in the thesis
                return 0.0 if dist <= cfg.detection_radius else dist

            out.append(h)
        return out

    # -- running ---------------------------------------------------------------------------

    def use_alpha(self, alpha: float) -> None:
        """Make alpha current: its costs, and the refinements its searches kept."""
        self.alpha = alpha
        self.refined, self.terms = self._by_alpha.setdefault(alpha, ({}, {}))

    def forget(self) -> None:
        """Drop what earlier searches memoised (for comparisons that must start afresh)."""
        self.batches, self._by_alpha, self.null_cost, self.hypotheses_scored = {}, {}, {}, 0
        self.use_alpha(self.alpha)

    def search(self, alpha: float, time_limit: float | None):
        """Focal-MHA* over the tree for one alpha (costs depend on alpha; renders do not)."""
        self.use_alpha(alpha)
        cfg = self.cfg
        hs = [self.h_depth, self.h_overlap] + (self.detection_heuristics() if cfg.method == "d2p" else [])
        return improved_mha_star(self, None, hs, w=cfg.w, variant="focal", limits=Limits(time=time_limit, expansions=cfg.max_expansions))

    def dive(self, alpha: float, deadline: float | None = None, beam: int = 3):
        """Complete a scene depth first: from the root, add the cheapest successor each time.

        The cheapest ``beam`` successors of a state get their true (lazily refined) cost and the
        best is taken, so the dive reasons about occlusion like the tree search but explores one
        path. It gives an answer when the search found no complete scene in its time. Returns
        (gids, cost).
        """
        self.use_alpha(alpha)
        s, g = self.start, 0.0
        while not self.is_goal(s):
            succ = self.successors(s)
            order = np.argsort(succ.costs, kind="stable")[:beam]
            best, best_c = None, math.inf
            for j in order:
                child = succ.states[j]
                c = succ.costs[j]
                if succ.lazy[j] and (deadline is None or time.perf_counter() < deadline):
                    c = self.evaluate(s, child)
                if c < best_c:
                    best, best_c = child, c
            s, g = best, g + best_c
        return s.gids, g

    def greedy(self, alpha: float):
        """The best single-object pose per object, no tree search (PERCH 2.0's fast mode), + ICP."""
        self.use_alpha(alpha)
        root = self.start
        succ = self.successors(root)
        order = np.argsort(succ.costs, kind="stable")
        chosen: list[int] = []
        left = Counter(self.counts)
        polys: list[np.ndarray] = []
        for j in order:
            st = succ.states[j]
            gid = st.gids[-1]
            name, i = self.gid_of[gid]
            if left[name] <= 0:
                continue
            hull = self.cand[name]["hulls"][i]
            if any(_overlaps(hull[None], p, self.cfg.collision_tolerance)[0] for p in polys):
                continue
            chosen.append(gid)
            polys.append(hull)
            left[name] -= 1
            if sum(left.values()) == 0:
                break
        # refine each against the scene without the others (they were scored alone)
        cost = 0.0
        for gid in chosen:
            child = _State((gid,))
            cost += self.evaluate(root, child) if self.cfg.icp else self.batch_terms(root.key, gid)[1]
        return chosen, cost

    def bf_icp(self, samples: int = 400, max_orders: int = 720):
        """Brute force ICP without rendering (BFw/oR, Sec. 3.6.3), the thesis's ICP baseline.

        Every grid hypothesis, locally ICP-aligned (the candidate sets already are), is scored by
        its ICP fitness: the mean squared distance (truncated at half a grid step) from the whole
        model's surface samples to the observed cloud, with no rendering, so no reasoning about
        self- or inter-object occlusion. Objects are placed in turn at their fittest location not
        taken by an earlier one; every ordering of the K objects is tried (up to ``max_orders``)
        and the ordering with the lowest total fitness wins. Returns (gids, total fitness).
        """
        import itertools

        from perch_jax.volume import _sample_surface

        tau = self.cfg.grid_step / 2
        tree = cKDTree(self.cloud.points)
        fit = {}
        for name, c in self.cand.items():
            pts, _ = _sample_surface(self.unique[name].mesh, samples, np.random.default_rng(0))
            P = np.einsum("nij,sj->nsi", c["table"][:, :3, :3], pts) + c["table"][:, None, :3, 3]
            d, _ = tree.query(P.reshape(-1, 3), distance_upper_bound=tau, workers=-1)
            fit[name] = (np.minimum(d, tau).reshape(len(P), samples) ** 2).mean(1) / tau**2
        rank = {n: np.argsort(f, kind="stable") for n, f in fit.items()}
        best, best_cost = None, math.inf
        for order in itertools.islice(dict.fromkeys(itertools.permutations([m.name for m in self.models])), max_orders):
            chosen, polys, total = [], [], 0.0
            for name in order:
                c = self.cand[name]
                for i in rank[name]:
                    if not any(_overlaps(c["hulls"][i][None], p, self.cfg.collision_tolerance)[0] for p in polys):
                        chosen.append(c["base"] + int(i))
                        polys.append(c["hulls"][i])
                        total += float(fit[name][i])
                        break
                else:
                    chosen.append(self.null_gid[name])
                    total += 1.0
            if total < best_cost:
                best, best_cost = chosen, total
        return best, best_cost

    def objects_of(self, gids, independent: bool = False) -> list[ObjectEstimate]:
        out, prefix = [], []
        for gid in gids:
            key = frozenset() if independent else frozenset(prefix)
            name, P, Tt, refined = self.placement(key, gid)
            _, i = self.gid_of[gid]
            if i < 0:
                self.not_found.append(name)
                prefix.append(gid)
                continue
            c = self.cand[name]
            t = self.terms.get((key, gid)) or (self.batch_terms(key, gid)[0] if key in self.batches else {})
            yaw = math.atan2(Tt[1, 0], Tt[0, 0]) - math.atan2(
                self.unique[name].resting.transforms[c["rest"][i]][1, 0], self.unique[name].resting.transforms[c["rest"][i]][0, 0]
            )
            out.append(
                ObjectEstimate(
                    name,
                    P,
                    Tt,
                    int(c["rest"][i]),
                    float(Tt[0, 3]),
                    float(Tt[1, 3]),
                    float((yaw + math.pi) % (2 * math.pi) - math.pi),
                    float(
                        self.edge_costs({k: np.array([v]) for k, v in t.items()}, np.array([t["residual"]]) if "residual" in t else None)[0]
                    )
                    if t
                    else math.nan,
                    t,
                    refined,
                )
            )
            prefix.append(gid)
        return out


def estimate(
    observation: Observation,
    objects,
    config: EstimatorConfig | None = None,
    *,
    camera_from_table=None,
    mask=None,
    bounds=None,
    scorer=None,
    progress=None,
) -> Result:
    """Estimate the poses of ``objects`` (a list of ObjectModel; repeat a model for replicates).

    See the module docstring. ``camera_from_table`` skips plane estimation; ``mask`` (image) and
    ``bounds`` (table-frame x_min, x_max, y_min, y_max) restrict the workspace.
    """
    cfg = config or EstimatorConfig()
    t0 = time.perf_counter()
    P = Perch(observation, objects, cfg, camera_from_table=camera_from_table, mask=mask, bounds=bounds, scorer=scorer, progress=progress)
    say = P.say
    particles = []
    if cfg.method in ("greedy", "bficp"):
        gids, cost = P.greedy(cfg.alpha) if cfg.method == "greedy" else P.bf_icp()
        objs = P.objects_of(gids, independent=True)
        status, bound, st = "solved", math.inf, {}
    else:
        alphas = list(cfg.alpha_sweep) if cfg.alpha_sweep and cfg.clutter_mode else [cfg.alpha]
        runs = []
        # 90 % of what is left to the search; the rest for a dive if it finds no complete scene
        left = None if cfg.time_limit is None else max(0.5, 0.9 * (cfg.time_limit - (time.perf_counter() - t0)))
        for a in alphas:
            res = P.search(a, None if left is None else left / len(alphas))
            say(
                f"alpha {a:g}: {res.status}, cost {res.cost:.4f}, {res.stats.expanded} expansions, {res.stats.generated} successors [{time.perf_counter() - t0:.1f} s]"
            )
            runs.append((a, res))
        a, res = min(runs, key=lambda r: (r[0] != cfg.alpha, r[1].cost))
        P.use_alpha(a)  # its refined poses
        st = res.stats.as_dict()
        dived = None
        if res.status != "solved":  # out of time: a scene completed depth first may be better
            dived = P.dive(a, None if cfg.time_limit is None else t0 + cfg.time_limit)
            say(f"depth-first completion: cost {dived[1]:.4f} [{time.perf_counter() - t0:.1f} s]")
        if dived is not None and (res.goal is None or dived[1] < res.cost):
            gids, cost = dived
            objs = P.objects_of(gids)
            lb = res.lower_bound
            status = "fallback" if res.goal is None else res.status
            bound = cost / lb if lb > 0 and math.isfinite(lb) else math.inf
        else:
            gids = res.goal.gids
            objs = P.objects_of(gids)
            cost, status, bound = res.cost, res.status, res.bound
        if len(runs) > 1:
            particles = _particles(P, runs)
    placements = [Placement.of(o.model, o.pose) for o in objs]
    ev = P.scorer.evaluate(P.scene, placements)
    depth = ev.pop("depth")
    stats = dict(
        st,
        hypotheses=P.n_hypotheses,
        hypotheses_scored=P.hypotheses_scored,
        seconds=round(time.perf_counter() - t0, 3),
        not_found=sorted(set(P.not_found)),
    )
    return Result(
        objs,
        float(cost),
        float(bound),
        status,
        cfg.method,
        P.T_ct,
        ev,
        np.where(np.isfinite(depth), depth, 0),
        P.scorer.scoring_depth(P.scene),
        stats,
        particles,
    )


def _particles(P: Perch, runs) -> list:
    """Group the alpha sweep's solutions into weighted pose particles (Eq. 4.7, uniform prior)."""
    groups: list[dict] = []
    for a, res in runs:
        if res.goal is None:
            continue
        P.use_alpha(a)
        objs = P.objects_of(res.goal.gids)
        key = sorted((o.model, round(o.x / 0.01), round(o.y / 0.01), round(o.yaw / math.radians(10))) for o in objs)
        for g in groups:
            if g["key"] == key:
                g["alphas"].append(a)
                break
        else:
            groups.append({"key": key, "alphas": [a], "objects": objs})
    n = sum(len(g["alphas"]) for g in groups)
    return [{"weight": len(g["alphas"]) / n, "alphas": g["alphas"], "objects": g["objects"]} for g in groups]
