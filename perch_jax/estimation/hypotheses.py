"""Hypothesis generation (thesis Sec. 3.6.2): every model's grid poses, refined by ICP and rendered once.

For every model, every resting pose x a grid of (x, y) cells near the observed points x yaws (fewer
for symmetric objects). With ``icp`` every grid hypothesis is refined against the observation in
one batch (the scorer's planar ICP), those that found no observed surface to lock onto are dropped,
and of each group that converged to the same place the best-supported one is kept. The survivors
are rendered once, as a scorer candidate set per model, and scored alone against the frame (the
root's successors): per model the ``root_keep`` cheapest and the ``root_keep`` best-fitting on
their unhidden part stay (:func:`best_at_root`), then the polish (:func:`_polish`). The local 6-DoF
ICP before the cull (``max_lift``, ``max_tilt_deg``) moves hypotheses a little off the plane; with
``keep_planar`` (config.keeps_planar) a survivor it moved keeps its planar pose beside it (on synthetic
views the move alone took partly hidden objects off their right pose). With a coarser ``cull_width`` the cull
renders and scores on a coarser image, the survivors again at the search's. The scene tree composes
those memoised renders with each parent's depth. Each hypothesis has a global id (gid); each model
also gets one "not found" placement, so the search can always complete a scene.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from perch_jax.errors import InputError
from perch_jax.estimation.config import keeps_planar
from perch_jax.estimation.footprints import hulls as footprint_hulls
from perch_jax.estimation.icp import apply_6dof
from perch_jax.estimation.tops import tops
from perch_jax.geometry.models import ObjectModel
from perch_jax.geometry.volume import sample_surface
from perch_jax.scene.table import table_poses
from perch_jax.scoring.requests import edge_cost

# The local 6-DoF ICP starts from the planar-refined poses and corrects them a little: fewer
# iterations and samples than the planar ICP. Measured on the LM-O real frame (49,585
# hypotheses, warm): 28.7 s at 15 iterations x 400 samples, 5.7 s at 6 x 200; the real frames
# gave 6 of 14 objects with either (BENCHMARKS.md, real frames).
LIFT_ITERATIONS = 6
LIFT_SAMPLES = 200
# the polish of the root cull's survivors (_polish): pairing distance, x-y and yaw limits x POLISH_REACH
# (3/4 of a grid and a yaw step), tilt x POLISH_TILT (twice max_tilt_deg)
POLISH_REACH = 3.0
POLISH_TILT = 2.0
POLISH_ITERATIONS = 25
POLISH_SAMPLES = 400
# places for hypotheses on observed tops, besides the table's: a share of root_keep per ranking
# of the root cull (best_at_root) and of max_hypotheses in the grid budget (_within_budget)
RAISED_SHARE = 0.25


@dataclasses.dataclass
class Hypotheses:
    """The rendered hypotheses of every model.

    Attributes:
      cand: model name -> dict of its candidate set: ``cid`` (the scorer's id), and per hypothesis
        (N,) ``rest``, ``x``, ``y``, ``yaw``; (N, 4, 4) ``table`` (table-from-model) and ``camera``
        (camera-from-model) poses; ``z`` (N,), the height of what it rests on (0: the table,
        else an observed top); ``base`` (the gid of its first hypothesis) and ``n``.
      gid_of: gid -> (model name, index in its set; -1 for the model's "not found" placement).
      null_gid: model name -> the gid of its "not found" placement.
      n: the number of hypotheses (not-found placements excluded).
      n_grid: the number of grid hypotheses before the budget, ICP and pruning.
      unpolished: the models whose polish was skipped to keep the set-up within its deadline
        (config.setup_deadline; their survivors as the set-up ICP left them).
    """

    cand: dict
    gid_of: list
    null_gid: dict
    n: int
    n_grid: int = 0
    unpolished: tuple = ()


def yaw_period(model: ObjectModel, rest_T: np.ndarray, tol: float = 0.002) -> float:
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
    pts, _ = sample_surface(model.mesh, 2000, np.random.default_rng(0))
    p = pts @ rest_T[:3, :3].T
    c, sn = math.cos(period), math.sin(period)
    q = p @ np.array([[c, -sn, 0], [sn, c, 0], [0, 0, 1]]).T
    d, _ = cKDTree(p).query(q)
    return period if float(np.percentile(d, 95)) <= tol else 2 * math.pi


class Grid(NamedTuple):
    """A model's grid hypotheses, (N,) each: resting pose index, x, y, yaw; support, how many
    observed points their footprint disc holds; and z, the height of the surface they rest on
    (0: the table; else an observed top, see :func:`tops`)."""

    rest: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    support: np.ndarray
    z: np.ndarray


def _grid(model: ObjectModel, cells: np.ndarray, tree: cKDTree, yaw_step_deg: float, top: np.ndarray | None = None) -> Grid:
    """(rest, x, y, yaw, support, z) of the model's grid hypotheses: cells whose footprint
    disc holds observed points; support is how many it holds. With ``top`` ((C,) heights, NaN
    for none) a cell with a top also gets the hypotheses resting on it."""
    rests, X, Y, A, support, Z = [], [], [], [], [], []
    for k, T in enumerate(model.resting.transforms):
        period = yaw_period(model, T)
        yaws = np.array([0.0]) if period == 0 else np.arange(0, period - 1e-9, math.radians(yaw_step_deg))
        fp = footprint_hulls(model, T, np.array([0.0]))[0]
        radius = float(np.linalg.norm(fp, axis=1).max())
        held = np.asarray(tree.query_ball_point(cells, radius, return_length=True))
        near = held > 0
        c, h, z = cells[near], held[near], np.zeros(int(near.sum()))
        if top is not None:
            up = near & np.isfinite(top)
            c, h, z = np.concatenate([c, cells[up]]), np.concatenate([h, held[up]]), np.concatenate([z, top[up]])
        for a in yaws:
            rests.append(np.full(len(c), k))
            X.append(c[:, 0])
            Y.append(c[:, 1])
            A.append(np.full(len(c), a))
            support.append(h)
            Z.append(z)
    rests, X, Y, A, support, Z = (np.concatenate(v) if v else np.zeros(0) for v in (rests, X, Y, A, support, Z))
    return Grid(rests, X, Y, A, support, Z)


def _within_budget(grids: dict, budget: int) -> dict:
    """Each model's grid cut to its share of ``budget`` hypotheses, keeping those whose footprint
    disc holds the most observed points (a cheap root score: no rendering). Shares go to each
    (model, resting pose) in proportion to its grid size, and the ranking is within it: a
    resting pose with a small footprint (a drill upright) holds fewer points than one lying down
    and must not lose all its cells to it. Hypotheses resting on observed tops (``z > 0``,
    ``stack_on_tops``) are a pool of their own with RAISED_SHARE x ``budget`` places, so that the
    table's hypotheses are those of a grid without tops (LM-O: the raised ones took the places of
    the cat's, BENCHMARKS.md). Returns model name -> indices kept (increasing)."""
    pools = {}
    for name, g in grids.items():
        raised = g.z > 0
        pools[name] = [np.flatnonzero(~raised), np.flatnonzero(raised)]
    keep = {name: [] for name in grids}
    for p, share in ((0, 1.0), (1, RAISED_SHARE)):
        total = sum(len(pools[name][p]) for name in grids)
        cap = share * budget
        for name, g in grids.items():
            idx = pools[name][p]
            if total <= cap or len(idx) == 0:
                keep[name].append(idx)
            else:
                keep[name].append(idx[_best_per_rest(g.rest[idx], g.support[idx], cap * len(idx) / total)])
    return {name: np.sort(np.concatenate(k)) for name, k in keep.items()}


def _best_per_rest(rests: np.ndarray, score: np.ndarray, budget: float) -> np.ndarray:
    """Increasing indices of about ``budget`` hypotheses (at least one per resting pose): each
    resting pose a share in proportion to its count, its highest-scoring ones."""
    parts = []
    for r in np.unique(rests):
        idx = np.flatnonzero(rests == r)
        share = max(1, int(budget * len(idx) / len(rests)))
        parts.append(idx[np.argsort(-score[idx], kind="stable")[:share]])
    return np.sort(np.concatenate(parts))


def _refine(scorer, scene, name, model, cfg, T_ct, rests, X, Y, A, Z):
    """Refine every grid hypothesis against the observation (Sec. 3.6.2), batched; drop those that
    found no observed surface to lock onto; keep one of each group that converged to the same place."""
    Tt = _poses(model, rests, X, Y, A, Z)
    motion, matches, facing = scorer.refine_poses(
        scene, name, T_ct @ Tt, np.stack([X, Y], 1), T_ct,
        max_dist=cfg.grid_step / 2, max_shift=cfg.grid_step / 2, max_turn=math.radians(cfg.yaw_step_deg) / 2,
        iterations=cfg.icp_iterations,
    )  # fmt: skip
    alive = matches >= np.maximum(8, cfg.min_support * facing)
    if len(alive) and not alive.any():  # keep the best-supported one: the model stays in the search (or is "not found")
        alive[int(np.argmax(matches))] = True
    rests, X, Y, A, motion, matches, Z = (v[alive] for v in (rests, X, Y, A, motion, matches, Z))
    moved = matches >= 10
    dx, dy, dth = (np.where(moved, motion[:, k], 0.0) for k in range(3))
    X, Y, A = X + dx, Y + dy, A + dth
    key = np.stack(
        [
            rests,
            np.round(X / 0.01),
            np.round(Y / 0.01),
            np.round((A % (2 * np.pi)) / (math.radians(cfg.yaw_step_deg) / 4)),
            np.round(Z / 0.01),
        ],
        1,
    )
    # of each group, keep the hypothesis with the most correspondences (the best fit)
    by_fit = np.argsort(-matches, kind="stable")
    _, first = np.unique(key[by_fit], axis=0, return_index=True)
    first = np.sort(by_fit[first])
    return rests[first], X[first], Y[first], A[first], matches[first], Z[first]


def _poses(model, rests, X, Y, A, Z) -> np.ndarray:
    """(N, 4, 4) table-from-model poses of hypotheses resting at heights Z (0: on the table)."""
    Tt = table_poses(model.resting.transforms, rests.astype(int), X, Y, A)
    Tt[:, 2, 3] += Z
    return Tt


def z_ranges(model, Tt: np.ndarray) -> np.ndarray:
    """(N, 2) lowest and highest table-frame height of the model at table poses (N, 4, 4)."""
    v = model.mesh.vertices
    v = v[np.linspace(0, len(v) - 1, min(len(v), 400)).astype(int)]
    z = v @ Tt[:, 2, :3].T + Tt[:, 2, 3]  # (V, N)
    return np.stack([z.min(0), z.max(0)], 1)


def _lift(scorer, scene, name, cfg, T_ct, Tt, X, Y, A, *, reach=1.0, tilt_reach=1.0, iterations=LIFT_ITERATIONS, samples=LIFT_SAMPLES):
    """Local 6-DoF ICP of the planar-refined survivors (``max_lift``, ``max_tilt_deg``): their poses
    may leave the plane a little (see scoring.refine.icp_local_points). Returns (table poses, x, y,
    yaw) moved by it; a hypothesis with under 10 correspondences stays where it was.

    ``reach`` scales the pairing distance and the x-y and yaw limits (1: a quarter grid step and
    of a yaw step), ``tilt_reach`` the tilt limit (1: ``max_tilt_deg``); the polish after the root
    cull uses POLISH_REACH and POLISH_TILT.
    """
    motion, matches, _ = scorer.refine_local_poses(
        scene, name, T_ct @ Tt, T_ct, max_dist=reach * cfg.grid_step / 4, max_shift=reach * cfg.grid_step / 4, max_lift=cfg.max_lift,
        max_turn=reach * math.radians(cfg.yaw_step_deg) / 4, max_tilt=tilt_reach * math.radians(cfg.max_tilt_deg), iterations=iterations, samples=samples,
    )  # fmt: skip
    out = apply_6dof(Tt, motion, matches)
    motion = np.where((matches >= 10)[:, None], motion, 0.0)  # the moves apply_6dof made
    dx, dy, dth = motion[:, 3], motion[:, 4], motion[:, 2]
    return out, X + dx, Y + dy, A + dth


def _polish(scorer, scene, name, model, cfg, T_ct, rests, X, Y, A, Tt, Z, fixed=0):
    """The root cull's survivors refined again by a wider, longer 6-DoF ICP at the search's
    resolution; per survivor the cheaper of its two poses (C-PERCH cost alone against the frame,
    the root's successor cost) is kept, so no survivor costs more than before. A polished pose
    must keep its lowest point within ``max_lift`` of where it rests (the table, or the top of
    height ``Z``): the wider tilt turns a pose about its origin and could sink it into the table.

    Why (LM-O, BENCHMARKS.md): the set-up ICP moves a hypothesis a quarter of a grid and yaw step,
    and the hypotheses nearest the truth were left 7-30 degrees off; their costs (0.9-1.4) put
    them behind placements on the clutter. Refined by this ICP, the best right survivor of the
    can, cat, driller and duck ranked first of its model by that cost (the holepuncher's fell
    from 20th to 51st: hence the per-survivor choice).
    Returns (candidate set id at ``scene``, rests, X, Y, A, Tt, Z) of the chosen poses, then of
    the last ``fixed`` hypotheses (``keep_planar``'s planar poses) as they were, not polished.
    """
    wide = dict(reach=POLISH_REACH, tilt_reach=POLISH_TILT, iterations=POLISH_ITERATIONS, samples=POLISH_SAMPLES)
    n = len(X) - fixed
    Tp, Xp, Yp, Ap = _lift(scorer, scene, name, cfg, T_ct, Tt[:n], X[:n], Y[:n], A[:n], **wide)
    cid2 = scorer.add_candidates(scene, name, T_ct @ np.concatenate([Tt[:n], Tp, Tt[n:]]))
    cost, fit = root_costs(scorer, cid2, cfg)
    # the polished pose where it is cheaper, and fits its unhidden part no worse (the root cull's
    # two rankings): a hidden object's right pose pays the clutter term here, before its
    # occluder is placed, and must not give way to a pose that only hides less
    take = (cost[n : 2 * n] < cost[:n]) & (fit[n : 2 * n] <= fit[:n])
    take &= np.abs(z_ranges(model, Tp)[:, 0] - Z[:n]) <= cfg.max_lift + 1e-9
    rows = np.where(take, np.arange(n, 2 * n), np.arange(n))
    order = np.argsort(rows)  # subset_candidates wants increasing rows: the unpolished first, every array in that order
    cid = scorer.subset_candidates(cid2, np.concatenate([rows[order], np.arange(2 * n, 2 * n + fixed)]))
    scorer.drop_candidates(cid2)

    def pick(a, b=None):
        head = a[:n] if b is None else np.where(take.reshape((-1,) + (1,) * (a.ndim - 1)), b, a[:n])
        return np.concatenate([head[order], a[n:]])

    return cid, pick(rests), pick(X, Xp), pick(Y, Yp), pick(A, Ap), pick(Tt, Tp), pick(Z)


def root_costs(scorer, cid: str, cfg) -> tuple[np.ndarray, np.ndarray]:
    """(N,) C-PERCH costs and (N,) fits (the cost without the clutter term) of a candidate set's
    hypotheses, each scored alone against the frame as the root's successors are; inf where a
    hypothesis shows too little of itself unhidden to be a successor (``cfg.shown``)."""
    k = scorer.score_candidates(cid, (), clutter=True).counts
    seen = cfg.shown(k)  # as the tree's successors must
    cost = np.where(seen, edge_cost(k, alpha=cfg.alpha, normalize=cfg.normalize), np.inf)
    fit = np.where(seen, edge_cost(k, normalize=cfg.normalize), np.inf)
    return cost, fit


def best_at_root(scorer, cid: str, cfg, raised: np.ndarray | None = None) -> np.ndarray:
    """(M,) increasing indices of the hypotheses of a candidate set that survive the root score.

    Each hypothesis is scored alone against the frame (the root's successors, C-PERCH counts).
    Kept: the ``root_keep`` cheapest by C-PERCH cost (normalised as configured), and the
    ``root_keep`` that fit best on their unhidden part (the cost without the clutter term); only
    hypotheses the tree would keep as successors compete (unhidden pixels at least
    ``min_visible`` of the drawn ones, and 8): an occluded object's true pose pays the clutter term
    at the root, where its occluder is not yet placed, and would otherwise be ranked low.

    ``raised`` ((N,) bool, ``stack_on_tops``): hypotheses resting on an observed top rather than
    the table compete among themselves for RAISED_SHARE x ``root_keep`` places of their own per
    ranking, the table's keep their ``root_keep``: a top of the unmodelled clutter offers many
    cheap raised placements, which would otherwise take the places of the table's (LM-O's cat,
    BENCHMARKS.md), so the table's survivors are those of a cull without ``stack_on_tops``.
    """
    cost, fit = root_costs(scorer, cid, cfg)
    n = cfg.root_keep
    if raised is None or not raised.any() or raised.all():
        return cheapest_and_best_fitting(cost, fit, np.arange(len(cost)), n)
    return np.union1d(
        cheapest_and_best_fitting(cost, fit, np.flatnonzero(~raised), n),
        cheapest_and_best_fitting(cost, fit, np.flatnonzero(raised), max(1, round(RAISED_SHARE * n))),
    )


def cheapest_and_best_fitting(cost: np.ndarray, fit: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    """Increasing indices, among ``idx``, of the ``n`` cheapest by ``cost`` and the ``n`` best by
    ``fit`` ((N,) each, as :func:`root_costs` gives them): the root cull's two rankings."""
    return np.union1d(idx[np.argsort(cost[idx], kind="stable")[:n]], idx[np.argsort(fit[idx], kind="stable")[:n]])


def build_hypotheses(
    scorer,
    scene: str,
    models: dict,
    cfg,
    region,
    T_ct: np.ndarray,
    cloud: np.ndarray,
    say,
    t0: float,
    search_scene: str | None = None,
    cull_scene: str | None = None,
    setup_end: float | None = None,
) -> Hypotheses:
    """Generate, refine and render every model's hypotheses (see the module docstring).

    Args:
      scorer, scene: the scorer and its scene id (the object points of the frame).
      models: model name -> ObjectModel (each model once, replicates share its hypotheses).
      cfg: the EstimatorConfig; region: table-frame (x_min, x_max, y_min, y_max) search region.
      T_ct: (4, 4) camera-from-table; cloud: (P, 3) table-frame observed object points.
      say, t0: progress callback and the estimate's start time (for its messages).
      search_scene: the same frame at the search's scoring resolution, if it differs from
        ``scene``'s: the root cull's survivors are rendered again there.
      cull_scene: the same frame at a coarser resolution, where every hypothesis is rendered and
        scored for the root cull (``search_scene`` must then be given: the survivors are
        rendered again there); None: ``scene``.
      setup_end: a model's polish that would end after this (time.perf_counter()) is skipped
        (``unpolished``); None: every model is polished.
    """
    x0, x1, y0, y1 = region
    xs = np.arange(x0, x1 + 1e-9, cfg.grid_step)
    ys = np.arange(y0, y1 + 1e-9, cfg.grid_step)
    GX, GY = np.meshgrid(xs, ys, indexing="ij")
    cells = np.stack([GX.reshape(-1), GY.reshape(-1)], 1)
    tree = cKDTree(cloud[:, :2])
    cand, gid_of, total = {}, [], 0
    polish_s, unpolished = [], []  # the polish, the set-up's one optional step, timed
    top = tops(cloud, cells, cfg.grid_step) if cfg.stack_on_tops else None
    grids = {name: _grid(m, cells, tree, cfg.yaw_step_deg, top) for name, m in models.items()}
    for name, g in grids.items():
        if len(g.x) == 0:
            raise InputError("objects", f"no hypothesis of {name} fits the observed points")
    n_grid = sum(len(g.x) for g in grids.values())
    keep = _within_budget(grids, cfg.max_hypotheses)
    n_kept = sum(len(k) for k in keep.values())
    if n_kept < n_grid:
        say(
            f"{n_grid} grid hypotheses exceed max_hypotheses={cfg.max_hypotheses}: kept the best-supported {n_kept} (shares per model and resting pose)"
        )
    for name, m in models.items():
        rests, X, Y, A, _, Z = (v[keep[name]] for v in grids[name])
        if cfg.icp:
            rests, X, Y, A, matches, Z = _refine(scorer, scene, name, m, cfg, T_ct, rests, X, Y, A, Z)
            budget = cfg.pre_render_budget
            if budget is not None and len(X) > budget:
                # before the 6-DoF ICP and rendering: the best-matched (most ICP correspondences),
                # per resting pose in proportion to its count
                kept = _best_per_rest(rests, matches, budget)
                rests, X, Y, A, Z = (v[kept] for v in (rests, X, Y, A, Z))
        if len(X) == 0:
            raise InputError("objects", f"no hypothesis of {name} fits the observed points")
        Tt = _poses(m, rests, X, Y, A, Z)
        lifts = cfg.icp and (cfg.max_lift > 0 or cfg.max_tilt_deg > 0)
        planar = (Tt, X, Y, A) if lifts and keeps_planar(cfg) else None
        if lifts:
            Tt, X, Y, A = _lift(scorer, scene, name, cfg, T_ct, Tt, X, Y, A)
        cid = scorer.add_candidates(cull_scene or scene, name, T_ct @ Tt)
        if cfg.root_keep is not None and len(X) > cfg.root_keep:
            kept = best_at_root(scorer, cid, cfg, Z > 0 if cfg.stack_on_tops else None)
            cid_all, cid = cid, scorer.subset_candidates(cid, kept)
            scorer.drop_candidates(cid_all)
            rests, X, Y, A, Tt, Z = (v[kept] for v in (rests, X, Y, A, Tt, Z))
            planar = None if planar is None else tuple(v[kept] for v in planar)
        moved = None if planar is None else np.abs(planar[0] - Tt).reshape(len(Tt), -1).max(1) > 1e-9
        n_planar = 0 if moved is None else int(moved.sum())
        if n_planar:  # the moved survivors' planar poses, after them, beside their (polished) moves
            rests, Z, Tt, X, Y, A = (np.concatenate([a, b[moved]]) for a, b in zip((rests, Z, Tt, X, Y, A), (rests, Z, *planar)))
        polish = lifts and cfg.polish
        if polish and setup_end is not None and time.perf_counter() + (np.mean(polish_s) if polish_s else 0.0) > setup_end:
            polish = False
            unpolished.append(name)
        if polish:
            scorer.drop_candidates(cid)
            tp = time.perf_counter()
            cid, rests, X, Y, A, Tt, Z = _polish(scorer, search_scene or scene, name, m, cfg, T_ct, rests, X, Y, A, Tt, Z, n_planar)
            polish_s.append(time.perf_counter() - tp)
        elif search_scene is not None or n_planar:  # rendered again at the search's resolution (with the planar poses)
            cid_coarse, cid = cid, scorer.add_candidates(search_scene or scene, name, T_ct @ Tt)
            scorer.drop_candidates(cid_coarse)
        Tc = T_ct @ Tt
        base = len(gid_of)
        gid_of += [(name, i) for i in range(len(X))]
        cand[name] = {
            "cid": cid, "rest": rests.astype(int), "x": X, "y": Y, "yaw": A, "table": Tt, "camera": Tc,
            "z": Z,
            "base": base, "n": len(X),
        }  # fmt: skip
        total += len(X)
    # One "not found" placement per model: the search can always complete a scene, an object
    # that fits nowhere costing as much as the worst placement allowed.
    null_gid = {}
    for name in models:
        null_gid[name] = len(gid_of)
        gid_of.append((name, -1))
    per_model = ", ".join(f"{n}: {c['n']}" for n, c in cand.items())
    cut = f"; not polished, for time: {', '.join(unpolished)}" if unpolished else ""
    say(f"{total} hypotheses rendered ({per_model}){cut} [{time.perf_counter() - t0:.1f} s]")
    return Hypotheses(cand, gid_of, null_gid, total, n_grid, tuple(unpolished))
