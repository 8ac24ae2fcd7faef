"""PERCH set-up (thesis Sec. 3.6.2): one estimation problem, ready to search.

:func:`set_up` checks the models, finds the table (or takes ``camera_from_table``), keeps the
points standing on it, registers the object points as a scorer scene and generates the
hypotheses (:mod:`perch_jax.estimation.hypotheses`).
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter

import numpy as np

from perch_jax.errors import InputError
from perch_jax.estimation.config import EstimatorConfig, parse_detection, setup_deadline
from perch_jax.estimation.hypotheses import Hypotheses, build_hypotheses
from perch_jax.estimation.icp import ObservedCloud
from perch_jax.geometry.camera import Camera
from perch_jax.geometry.models import ObjectModel
from perch_jax.scene.observation import Observation, scoring_factor
from perch_jax.scene.preprocess import Preprocessed, preprocess
from perch_jax.scene.support import Table, estimate_table
from perch_jax.scene.table import check_rigid
from perch_jax.scoring.scorer import Scorer


@dataclasses.dataclass
class Problem:
    """One frame and its models, set up for the search.

    Attributes:
      cfg: the configuration; say: progress callback; t0: when set-up began (perf_counter).
      models: the objects to place, replicates repeated; counts: model name -> how many;
        unique: model name -> ObjectModel; K: number of objects.
      pre: the preprocessed frame (table, object points, region).
      T_ct, T_tc: (4, 4) camera-from-table and its inverse.
      scorer, scene: the scorer and the id of the frame's scene in it; cam: the scoring-resolution
        camera; n_obs: observed points at scoring resolution.
      cloud: the observed object points in the table frame (KD-tree for ICP).
      hyp: the rendered hypotheses.
    """

    cfg: EstimatorConfig
    say: object
    t0: float
    models: list
    counts: Counter
    unique: dict
    K: int
    pre: Preprocessed
    T_ct: np.ndarray
    T_tc: np.ndarray
    scorer: Scorer
    scene: int
    cam: Camera
    n_obs: int
    cloud: ObservedCloud
    hyp: Hypotheses

    def to_table(self, pts_cam: np.ndarray) -> np.ndarray:
        """(N, 3) camera-frame points in the table frame."""
        return to_table(self.T_tc, pts_cam)


def to_table(T_tc: np.ndarray, pts_cam: np.ndarray) -> np.ndarray:
    return pts_cam @ T_tc[:3, :3].T + T_tc[:3, 3]


def given_table(camera_from_table, shape) -> Table:
    """The support plane of a user-given camera-from-table transform (no plane estimation)."""
    T = check_rigid(camera_from_table, "camera_from_table")
    if np.linalg.inv(T)[2, 3] <= 0:
        raise InputError("camera_from_table", "the camera is not above the table: the table frame's +z must point to the camera's side")
    n = T[:3, 2]
    return Table(n, -float(n @ T[:3, 3]), T, np.zeros(shape, bool), np.zeros((0, 2)), 0.0)


def check_up(up) -> np.ndarray:
    """A camera-frame "up" hint as a unit (3,) vector, or InputError naming ``up``."""
    try:
        u = np.asarray(up, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError("up", "must be 3 numbers (a direction in the camera frame)") from None
    if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-9:
        raise InputError("up", f"must be 3 finite numbers, not all zero, got {up!r}")
    return u / np.linalg.norm(u)


MIN_OBJECT_PIXELS = 200  # search_width "auto": the smallest model should cover this many pixels


def auto_width(cam: Camera, models: list[ObjectModel], depth: np.ndarray, start: int, limit: int, target: float = MIN_OBJECT_PIXELS) -> int:
    """The coarsest width of ``start`` x 2^k (at most ``limit`` and the image's width) at which the
    smallest model, at the median depth of the (H, W) object points, covers about ``target``
    pixels: its mean bounding-box face area (a, b, c the box's sides: (ab + bc + ca) / 3) times
    (f / z)^2, f the focal length at that width."""
    z = float(np.median(depth[depth > 0]))
    area = min((lambda e: (e[0] * e[1] + e[1] * e[2] + e[2] * e[0]) / 3)(np.sort(m.mesh.extents)) for m in models)
    width = start
    while width * 2 <= min(limit, cam.width):
        f = cam.fx / scoring_factor(cam, width)
        if area * (f / z) ** 2 >= target:
            break
        width *= 2
    return width


def auto_search_width(cam: Camera, models: list[ObjectModel], depth: np.ndarray, scoring_width: int, limit: int = 640) -> int:
    """search_width "auto": :func:`auto_width` from ``scoring_width`` up, for MIN_OBJECT_PIXELS."""
    return auto_width(cam, models, depth, scoring_width, limit)


def search_width_of(cam: Camera, models: list[ObjectModel], depth: np.ndarray, config) -> int | None:
    """The search's scoring width: ``config.search_width``, "auto" resolved by :func:`auto_search_width`."""
    w = config.search_width
    return auto_search_width(cam, models, depth, config.scoring_width) if w == "auto" else w


def auto_cull_width(cam: Camera, models: list[ObjectModel], depth: np.ndarray, scoring_width: int) -> int:
    """cull_width "auto": :func:`auto_width` from 40 px up to ``scoring_width``, for a quarter of
    MIN_OBJECT_PIXELS (a coarse image ranks the hypotheses of large objects as well)."""
    return auto_width(cam, models, depth, 40, scoring_width, MIN_OBJECT_PIXELS / 4)


@dataclasses.dataclass
class Frame:
    """A validated frame on its table, registered as a scorer scene (what every method needs).

    models: the objects, replicates repeated; unique: name -> ObjectModel; pre: the preprocessed
    frame (table removed); T_ct, T_tc: camera-from-table and its inverse; scorer: the scorer, the
    models registered (each method registers the frame at the widths it scores at)."""

    say: object
    t0: float
    models: list
    unique: dict
    pre: Preprocessed
    T_ct: np.ndarray
    T_tc: np.ndarray
    scorer: Scorer


def prepare(
    observation: Observation,
    objects,
    config: EstimatorConfig,
    *,
    camera_from_table=None,
    up=None,
    mask=None,
    bounds=None,
    scorer=None,
    progress=None,
) -> Frame:
    """Validate, find the table (or take ``camera_from_table``), keep the points standing on it
    and register the models with the scorer."""
    config.validate()
    say = progress or (lambda s: None)
    t0 = time.perf_counter()
    models: list[ObjectModel] = list(objects)
    if not models:
        raise InputError("objects", "give at least one object model")
    for m in models:
        if not isinstance(m, ObjectModel):
            raise InputError("objects", f"expected ObjectModel instances, got {type(m).__name__}")
    unique = {m.name: m for m in models}
    for d in config.detections or ():  # before the set-up, not after it
        label = parse_detection(d).label
        if label not in unique:
            raise InputError("detections.label", f"unknown model {label!r} (the objects: {', '.join(sorted(unique))})")
    if camera_from_table is not None:
        table = given_table(camera_from_table, observation.depth.shape)
    elif up is not None:
        table = estimate_table(observation, up_hint=check_up(up))
    else:
        table = estimate_table(observation)
    pre = preprocess(observation, table, mask=mask, bounds=bounds)
    T_ct = pre.table.camera_from_table
    T_tc = np.linalg.inv(T_ct)
    say(
        f"table found; {int(pre.objects.sum())} object points; region x {pre.region[0]:.2f}..{pre.region[1]:.2f} m, y {pre.region[2]:.2f}..{pre.region[3]:.2f} m"
    )
    scorer = scorer or Scorer()
    for m in unique.values():
        scorer.add_model(m)
    return Frame(say, t0, models, unique, pre, T_ct, T_tc, scorer)


def set_up(
    observation: Observation,
    objects,
    config: EstimatorConfig,
    *,
    camera_from_table=None,
    up=None,
    mask=None,
    bounds=None,
    scorer=None,
    progress=None,
) -> Problem:
    """Validate, find the table, preprocess, register the scene and build the hypotheses.

    ``camera_from_table`` (4x4) gives the table instead of estimating it; ``up`` (a camera-frame
    direction) is the hint the table's normal is looked for around.
    """
    return build(
        prepare(
            observation,
            objects,
            config,
            camera_from_table=camera_from_table,
            up=up,
            mask=mask,
            bounds=bounds,
            scorer=scorer,
            progress=progress,
        ),
        config,
    )


def build(frame: Frame, config: EstimatorConfig, setup_end: float | str | None = "auto") -> Problem:
    """The rest of :func:`set_up` on a prepared frame: register it, build the hypotheses. A
    model's polish that would end after ``setup_end`` (time.perf_counter()) is skipped
    (``hyp.unpolished``); "auto": config.setup_deadline; None: every model is polished."""
    say, t0, models, unique, pre, T_ct, T_tc, scorer = (
        frame.say,
        frame.t0,
        frame.models,
        frame.unique,
        frame.pre,
        frame.T_ct,
        frame.T_tc,
        frame.scorer,
    )
    scene = scorer.add_scene(pre.observation, delta=config.delta, scoring_width=config.scoring_width)
    sc = scorer.scene(scene)
    cam = pre.observation.camera
    shapes = list(unique.values())

    def scene_at(width):
        """The frame registered again at ``width``, or None where it would equal ``scene``."""
        if width is None or scoring_factor(cam, width) == scoring_factor(cam, config.scoring_width):
            return None
        return scorer.add_scene(pre.observation, delta=config.delta, scoring_width=width)

    width = search_width_of(cam, shapes, pre.observation.depth, config)
    if config.search_width == "auto":
        say(f"search width {width} px (objects of about {MIN_OBJECT_PIXELS} pixels or more)")
    fine = scene_at(width)
    width = config.cull_width
    coarse = scene_at(auto_cull_width(cam, shapes, pre.observation.depth, config.scoring_width) if width == "auto" else width)

    def cloud_of(s):  # the scene's observed points, table frame
        return ObservedCloud(to_table(T_tc, s.camera.backproject(s.depth)[s.depth > 0]))

    cloud = cloud_of(sc)
    hyp = build_hypotheses(
        scorer,
        scene,
        unique,
        config,
        pre.region,
        T_ct,
        cloud.points,
        say,
        t0,
        search_scene=fine or (scene if coarse else None),
        cull_scene=coarse,
        setup_end=setup_deadline(t0, config) if setup_end == "auto" else setup_end,
    )
    if coarse is not None:
        scorer.drop_scene(coarse)
    if fine is not None:  # the search scores at the finer resolution
        scorer.drop_scene(scene)
        scene, sc = fine, scorer.scene(fine)
        cloud = cloud_of(sc)
    counts = Counter(m.name for m in models)
    return Problem(
        config, say, t0, models, counts, unique, len(models), pre, T_ct, T_tc, scorer, scene, sc.camera, sc.n_observed, cloud, hyp
    )
