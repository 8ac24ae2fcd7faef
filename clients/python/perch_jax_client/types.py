"""The service's answers as typed dicts (what ``Client`` and ``AsyncClient`` return): plain dicts
at run time, typed for editors and type checkers. Field by field they are the service's response
schemas (server/schemas.py, the OpenAPI schema at ``/openapi.json``)."""

from __future__ import annotations

from typing import Any, TypedDict


class Health(TypedDict):
    status: str
    version: str
    jax: str
    backend: str
    devices: list[str]
    queue_depth: int
    models: int
    scenes: int


class ModelInfo(TypedDict, total=False):
    id: str
    name: str
    units: str
    diameter_m: float
    extents_m: list[float]
    faces: int
    render_faces: int
    resting_poses: int
    symmetry: str
    source_file: str
    content_hash: str | None


class SceneInfo(TypedDict):
    id: str
    width: int
    height: int
    valid_pixels: int


class ScoreResult(TypedDict):
    """Per candidate: ``counts`` (name -> (B,) int32 numpy array), ``cost`` (B,) float32,
    ``residual`` (B,) int32 or None."""

    counts: dict[str, Any]
    cost: Any
    residual: Any
    n_observed: int
    window_exact: bool
    seconds: float


class ObjectEstimate(TypedDict):
    model: str
    pose: list[list[float]]  # 4x4 camera-from-model (m)
    pose_table: list[list[float]]
    rest: int
    x: float
    y: float
    yaw: float
    cost: float | None  # None: not finite
    terms: dict[str, Any]
    refined: bool


class EstimateResult(TypedDict):
    status: str
    method: str
    cost: float | None
    bound: float | None  # None: no finite bound
    objects: list[ObjectEstimate]
    camera_from_table: list[list[float]]
    explanation: dict[str, Any]
    stats: dict[str, Any]
    particles: list[dict[str, Any]]


class JobInfo(TypedDict):
    id: str
    state: str  # queued, running, done, cancelled, failed
    created: float
    updated: float
    frames: int
    frames_done: int
    frames_failed: int
    error: str | None
    spec: dict[str, Any]


class FrameResult(TypedDict, total=False):
    frame: int
    ok: bool
    seconds: float
    scene_id: int
    im_id: int
    status: str
    cost: float | None
    estimates: list[dict[str, Any]]  # BOP rows: obj_id, score, pose, time
    error: dict[str, Any]  # a failed frame: field, message


class JobResults(TypedDict):
    job: JobInfo
    frames: list[FrameResult]
