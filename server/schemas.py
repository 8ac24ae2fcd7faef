"""Request and response bodies of the service: the OpenAPI schema is generated from these."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class ArrayPayload(BaseModel):
    """An array: ``format`` "raw" (base64 of little-endian ``dtype`` bytes, C order, with ``shape``)
    or "npy" (base64 of a .npy file; dtype and shape are read from it)."""

    model_config = ConfigDict(extra="forbid")
    format: Literal["raw", "npy"] = "raw"
    dtype: str = "float32"
    shape: list[int] | None = None
    data: str


class Intrinsics(BaseModel):
    """Pinhole intrinsics of the full-resolution image (pixels; pixel centres at integers)."""

    model_config = ConfigDict(extra="forbid")
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class Frame(BaseModel):
    """An observed depth frame: ``depth_png`` (base64 of a 16-bit PNG, value x ``depth_scale`` =
    millimetres, 0: no depth) or ``depth`` ((H, W) metres, 0 or NaN: no depth); ``mask`` ((H, W),
    non-zero: the workspace); ``up`` (a camera-frame direction the table's normal is looked for
    around) or ``camera_from_table`` (4x4, metres; skips table finding)."""

    model_config = ConfigDict(extra="forbid")
    intrinsics: Intrinsics
    depth_png: str | None = None
    depth_scale: float = 1.0
    depth: ArrayPayload | None = None
    mask: ArrayPayload | None = None
    up: list[float] | None = Field(default=None, min_length=3, max_length=3)
    camera_from_table: list[list[float]] | None = None


class SceneInfo(BaseModel):
    id: str
    width: int
    height: int
    valid_pixels: int


class ModelInfo(BaseModel):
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
    content_hash: str | None = Field(default=None, description="perch_jax's preprocessing digest (ObjectModel.content_hash)")


class PlacementIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    model_id: str
    pose: list[float] = Field(min_length=16, max_length=16, description="row-major 4x4 camera-from-model (m)")


class ScoreOptions(BaseModel):
    """How candidates are scored: C-PERCH clutter (with penalty ``alpha``), the residual term,
    the outlier threshold ``delta`` (m), the scoring image width, cost normalisation."""

    model_config = ConfigDict(extra="forbid")
    clutter: bool = True
    residual: bool = False
    delta: float = 0.005
    scoring_width: int = 160
    alpha: float = 0.5
    normalize: bool = True


class Candidates(BaseModel):
    """Candidates added to a partial scene (``parent``, empty: single-object poses): the successor
    batch of one search expansion."""

    model_config = ConfigDict(extra="forbid")
    model_ids: list[str] = Field(min_length=1, description="one per candidate, or one for all")
    poses: ArrayPayload = Field(description="(B, 4, 4) camera-from-model poses, metres")
    parent: list[PlacementIn] = Field(default_factory=list)


class ScoreRequestIn(Candidates, ScoreOptions):
    """Candidates scored against a registered frame (``scene_id``)."""

    scene_id: str


class ScoreResponse(BaseModel):
    counts: dict[str, ArrayPayload]
    cost: ArrayPayload
    residual: ArrayPayload | None = None
    n_observed: int
    window_exact: bool
    seconds: float


class Detection(BaseModel):
    model_config = ConfigDict(extra="forbid")
    label: str
    box: list[float] = Field(min_length=4, max_length=4)
    confidence: float = 1.0


class EstimatorOptions(BaseModel):
    """Any field of ``perch_jax.EstimatorConfig``; unset fields keep the library's defaults."""

    model_config = ConfigDict(extra="forbid")
    method: Literal["perch", "cperch", "d2p", "greedy", "bficp", "ransac-tree", "ransac-greedy"] | None = None
    w: float | None = None
    grid_step: float | None = None
    yaw_step_deg: float | None = None
    delta: float | None = None
    alpha: float | None = None
    alpha_sweep: list[float] | None = None
    normalize: bool | None = None
    icp: bool | None = None
    icp_iterations: int | None = None
    time_limit: float | None = None
    max_expansions: int | None = None
    anytime: bool | None = None
    reorder: bool | None = None
    scoring_width: int | None = None
    occlusion_tolerance: float | None = None
    min_visible: float | None = None
    collision_tolerance: float | None = None
    detections: list[Detection] | None = None
    detection_threshold: float | None = None
    detection_radius: float | None = None
    clutter: bool | None = None
    max_hypotheses: int | None = None
    max_edge_cost: float | None = None
    null_cost: float | None = None
    min_support: float | None = None
    max_lift: float | None = None
    max_tilt_deg: float | None = None
    root_keep: int | None = None
    pre_render_keep: int | Literal["auto"] | None = None
    search_width: int | Literal["auto"] | None = None
    cull_width: int | Literal["auto"] | None = None
    stack_on_tops: bool | None = None
    polish: bool | None = None
    ransac_batch: int | None = None
    ransac_trials: int | None = None
    ransac_inlier_distance: float | None = None
    ransac_episodes: int | None = None
    w_decrement: float | None = None
    contact: bool | None = None
    seed: int | None = None
    geometric: Literal["ppf", "fpfh"] | None = None
    geometric_poses: bool | None = None
    geometric_edge_support: float | None = None
    geometric_matches: int | None = None
    ransac_icp: bool | None = None
    grid_candidates: int | None = None
    edge_search: Literal["mha", "aee", "lazy-wa"] | None = None
    search_variant: Literal["focal", "plus", "unconstrained"] | None = None
    existence_slack: float | None = None
    ransac_collisions: bool | None = None
    keep_planar: bool | None = None


class CorrespondencesIn(BaseModel):
    """Model-to-scene matches of one model for ransac-tree: ``model_points`` (model frame, m)
    matched to ``scene_points`` (camera frame, m) or to ``pixels`` ((column, row) keypoints of
    the frame, lifted by its depth)."""

    model_config = ConfigDict(extra="forbid")
    model: str
    model_points: list[list[float]] = Field(min_length=3, max_length=100_000)
    scene_points: list[list[float]] | None = Field(default=None, max_length=100_000)
    pixels: list[list[float]] | None = Field(default=None, max_length=100_000)


class EstimateRequest(BaseModel):
    """One frame (inline, or ``scene_id`` of a registered one) and the ids of the objects to place
    (repeat an id for replicates)."""

    model_config = ConfigDict(extra="forbid")
    frame: Frame | None = None
    scene_id: str | None = None
    objects: list[str] = Field(min_length=1, max_length=64)
    config: EstimatorOptions = Field(default_factory=EstimatorOptions)
    correspondences: list[CorrespondencesIn] | None = Field(
        default=None, max_length=64, description="method ransac-tree: matches per model (default: geometric matches)"
    )
    candidates: dict[str, list[list[list[float]]]] | None = Field(
        default=None, description="method ransac-tree: {model id: [4x4 camera-from-model poses]} from any learner"
    )


class ObjectOut(BaseModel):
    model: str
    pose: list[list[float]]
    pose_table: list[list[float]]
    rest: int
    x: float
    y: float
    yaw: float
    cost: float
    terms: dict
    refined: bool


class EstimateResponse(BaseModel):
    status: str
    method: str
    cost: float
    bound: float | None = Field(description="proven factor over the tree as the search left it; null: none proven")
    objects: list[ObjectOut]
    camera_from_table: list[list[float]]
    explanation: dict
    stats: dict
    particles: list[dict]


class Health(BaseModel):
    status: str
    version: str
    jax: str
    backend: str
    devices: list[str]
    queue_depth: int
    models: int
    scenes: int


class ErrorBody(BaseModel):
    field: str | None
    message: str


class UploadedFrame(BaseModel):
    """One frame of a job, and the ids a BOP results CSV names it by (``obj_ids``: one per
    entry of ``objects``; default 0); for ransac-tree, the frame's own ``correspondences`` and
    ``candidates`` (as in /v1/estimate)."""

    model_config = ConfigDict(extra="forbid")
    frame: Frame
    objects: list[str] = Field(min_length=1, max_length=64, description="model ids; repeat one for replicates")
    scene_id: int = 0
    im_id: int = 0
    obj_ids: list[int] | None = None
    correspondences: list[CorrespondencesIn] | None = Field(default=None, max_length=64)
    candidates: dict[str, list[list[list[float]]]] | None = None


class ScoreFrame(Candidates):
    """One frame of a scoring job and its candidates (see Candidates); ``scene_id``/``im_id`` name it."""

    frame: Frame
    scene_id: int = 0
    im_id: int = 0


class JobRequest(BaseModel):
    """Frames to work through, one after another.

    ``kind`` "estimate" (default): every image of a BOP folder under the server's data dir
    (``bop``, optionally only ``scene_ids``; the objects are ``obj_ids`` or each image's ground
    truth's), or ``frames`` uploaded with the job; ``config`` as for /v1/estimate.
    ``kind`` "score": the candidates of ``score_frames`` (uploaded), or the ground-truth poses of
    every image of ``bop`` (each object alone, or only ``obj_ids``), scored with ``score``'s
    options; a frame's result holds every candidate's cost and counts."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["estimate", "score"] = "estimate"
    bop: str | None = None
    scene_ids: list[int] | None = None
    obj_ids: list[int] | None = None
    frames: list[UploadedFrame] | None = Field(default=None, max_length=1000)
    score_frames: list[ScoreFrame] | None = Field(default=None, max_length=1000)
    config: EstimatorOptions = Field(default_factory=EstimatorOptions)
    score: ScoreOptions = Field(default_factory=ScoreOptions)


class JobInfo(BaseModel):
    id: str
    state: str
    created: float
    updated: float
    frames: int
    frames_done: int
    frames_failed: int
    error: str | None
    spec: dict


class ScorerCall(BaseModel):
    """One call of the Scorer interface, its arguments in the wire form of perch_jax_client.wire."""

    model_config = ConfigDict(extra="forbid")
    args: list = Field(default_factory=list)
    kwargs: dict = Field(default_factory=dict)


class ScorerSession(BaseModel):
    session: str
