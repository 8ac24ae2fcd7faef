"""What the estimator takes and gives: its configuration, D2P detections, and the result types."""

from __future__ import annotations

import dataclasses
import math
import numbers

import numpy as np

from perch_jax.errors import InputError

SHORT_TIME_LIMIT = 10.0  # seconds: at or below it, pre_render_keep='auto' cuts before rendering; no polish deadline
REORDER_SHARE = 0.5  # of the search's time left: the most one re-ordering step may take (estimator.search)
SETUP_SHARE = 0.6  # of the time limit: a model's polish that would end past it is skipped (hypotheses.py)
METHODS = ("perch", "cperch", "d2p", "greedy", "bficp", "ransac-tree", "ransac-greedy")
EDGE_SEARCHES = ("mha", "aee", "lazy-wa")  # ransac-tree's episode searches (edge_search)
SEARCH_VARIANTS = ("focal", "plus", "unconstrained")  # the tree searches' Improved MHA* variant (search_variant)
RANSAC_METHODS = ("ransac-tree", "ransac-greedy")


# the whole-number fields: (field, lowest, highest or None, what the error adds where None is
# allowed, or None where it is not)
WHOLE_NUMBERS = (
    ("seed", 0, None, None),
    ("max_expansions", 1, None, " or None"),
    ("root_keep", 1, None, " or None"),
    ("grid_candidates", 0, None, " (0: off) or None (auto)"),
    ("ransac_batch", 1, 100_000, None),
    ("ransac_trials", 1, 100_000, None),
    ("ransac_episodes", 1, None, " or None"),
    ("geometric_matches", 3, 10_000, " or None"),
)


def setup_deadline(t0: float, cfg) -> float | None:
    """When (time.perf_counter()) the set-up's polish stops starting: SETUP_SHARE of
    ``cfg.time_limit`` after ``t0``; None (every model polished) with no time limit or one of at
    most SHORT_TIME_LIMIT: at 10 s the cut lost the real frames LM-O's can and YCB-V 2's potted
    meat can, gained YCB-V 2's sugar box and saved no time, in two pairs of runs (BENCHMARKS.md
    "A deadline for the polish")."""
    if cfg.time_limit is None or cfg.time_limit <= SHORT_TIME_LIMIT:
        return None
    return t0 + SETUP_SHARE * cfg.time_limit


def keeps_planar(cfg) -> bool:
    """``cfg.keep_planar`` resolved: None (auto) is on for the grid methods and off for
    RANSAC-Tree's grid candidates. On a stacked 6-DoF scene (where most survivors move, and the
    planar poses are off every leaning object) they took the set-up from 1,708 hypotheses to
    2,889 and from 12.5 to 17.4 s warm, and in a cold process past a 30-s limit (BENCHMARKS.md
    "keep_planar on by default")."""
    return cfg.keep_planar if cfg.keep_planar is not None else cfg.method not in RANSAC_METHODS


def _check_whole_numbers(cfg) -> None:
    """InputError naming the first of WHOLE_NUMBERS that is not a whole number (an int or a numpy
    integer, not a bool) in its range."""
    for f, lo, hi, or_none in WHOLE_NUMBERS:
        v = getattr(cfg, f)
        if v is None and or_none is not None:
            continue
        if not (isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= lo and (hi is None or v <= hi)):
            span = f">= {lo}" if hi is None else f"between {lo} and {hi}"
            raise InputError(f, f"must be a whole number {span}{or_none or ''}, got {v!r}")


@dataclasses.dataclass
class Detection:
    """A 2-D detection for D2P: a model id, a box (x0, y0, x1, y1) in full-resolution pixels, a confidence."""

    label: str
    box: tuple[float, float, float, float]
    confidence: float = 1.0


def parse_detection(d) -> Detection:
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
    w: suboptimality bound of the first search (with ``anytime`` the later ones halve it towards
    1; RANSAC-Tree's episodes lower it by ``w_decrement``); None (default): 10, the thesis's value
    for PERCH and D2P (Sec. 5.2). At w = 2 the focal search completed no scene in 60 s on two of
    the three real frames; at 10 it completes one within 5 s on the YCB-V frames and then
    improves on it (BENCHMARKS.md, "A first search at w = 10"). RANSAC-Tree's default was 2 until
    2026-12-21: at 10 its LM-O search solves when its set-up leaves time, where 2 fell back; 30
    stacked scenes gave 0.837 against 0.817 (PPF) and 1.000 as before (drawn matches;
    BENCHMARKS.md). search_variant: the Improved MHA* variant of the tree searches (search.mha;
    cost <= w x the optimum for each, as its tests check on graphs with known optima): "focal" (default; its P-SET holds the states with g + h <= w x OPEN's least,
    which with the zero anchor and a cheap first placement keeps deep states out unless w is
    large), "unconstrained" (all of OPEN is the P-SET: the
    inadmissible heuristics reach complete scenes early) or "plus" (BENCHMARKS.md, real frames).
    grid_step: x-y discretisation (m); yaw_step_deg: yaw
    discretisation; delta: outlier threshold (m); alpha: C-PERCH clutter penalty; alpha_sweep:
    alphas for pose uncertainty (C-PERCH); normalize: Sec. 4.5.3 costs; icp: refine placements;
    time_limit: seconds from the estimate's start: the search stops at it, returning the best
    scene so far (or one completed depth first); above SHORT_TIME_LIMIT a model's polish that
    would end past SETUP_SHARE of it is skipped (``setup_deadline``; stats ``unpolished``). The
    rest of the set-up is not cut to fit, so a long set-up returns late: the 8-object LM-O frame
    took 21-23 s at a 10-s limit (warm, a 2-core box), and cutting its planar ICP to fit lost
    every one of its objects (BENCHMARKS.md "The time limit and the set-up");
    max_expansions: a budget of expansions over all searches (each may overshoot it by one round
    of its queues: 2 for C-PERCH), which makes a run reproducible on any machine when the time
    limit is not reached; anytime: keep searching with w falling towards 1 after a solution, while
    time and expansions are left; reorder: re-ordering moves (estimation.reorder) from each
    cheaper scene a search finds, for at most REORDER_SHARE of the search's time left; clutter: for
    "d2p", search in C-PERCH mode; max_edge_cost: successors dearer than this (at their grid pose,
    before refinement) are dropped; null_cost: the cost of declaring an object not found (with
    normalised costs, 1.0 is the cost of an object placed where nothing was observed);
    min_visible: a placement must show at least this fraction of its drawn pixels unhidden (not
    behind placed objects or observed clutter), so that no hidden guess is cheaper than "not
    found"; occlusion_tolerance: the fraction of its visible pixels by which a successor may hide
    the scene before it (monotone order);
    min_support: a hypothesis is kept when at least this fraction of its camera-facing surface
    samples found an observed surface point within half a grid step after refinement;
    max_lift, max_tilt_deg: how far set-up ICP may move a hypothesis off the plane (m) and tilt it
    (degrees); both 0: planar ICP (x, y, yaw) only. Defaults chosen on the real frames, where
    objects sit up to 17 mm and ~10 degrees off the fitted plane (BENCHMARKS.md, real frames).
    keep_planar: a survivor of the root cull the 6-DoF ICP moved keeps its planar pose beside it;
    None (auto): on for the grid methods, off for RANSAC-Tree's grid candidates (keeps_planar).
    C-PERCH, 30 s, one run each: 30 side views 0.870 against 0.852 without, 30 top-down views
    0.923 against 0.906; real frames 11 of 14 both ways, two pairs (BENCHMARKS.md "keep_planar on by default").
    root_keep: per model, how many hypotheses survive the root score (hypotheses.best_at_root:
    the cheapest alone, and as many best-fitting on their unhidden part; with keep_planar each
    survivor the 6-DoF ICP moved brings its planar pose too); None keeps all.
    pre_render_keep: per model, how many planar-refined hypotheses go on to the 6-DoF ICP and
    rendering (those with the most ICP correspondences, per resting pose by share); None
    (default): all. Correspondence counts rank small objects in clutter badly (LM-O's cat).
    "auto": 4 x root_keep at time limits of 10 s or less, else all; the default until 2026-12-24:
    at 10 s, warm, without it the real frames gave 11 of 14 against 9, the 30 side views 0.889
    against 0.870, the 30 top-down views 0.923 against 0.915 (BENCHMARKS.md "No pre-render cut").
    scoring_width: the width of the image hypotheses are generated and culled at;
    search_width: the width the search scores at (the root cull's survivors are rendered again
    there); None: scoring_width; "auto" (default): doubled from scoring_width (up to 640) until
    the smallest model covers about 200 pixels at the objects' median depth
    (problem.auto_search_width). cull_width: the width every hypothesis is rendered and scored
    at for the root cull (its survivors are rendered again at the search's width); None:
    scoring_width; "auto" (default): the coarsest of 40 x 2^k up to scoring_width where the
    smallest model covers about 50 pixels (problem.auto_cull_width): rendering every hypothesis
    is most of set-up when objects are large in the image. Both defaults chosen on the real
    frames and both synthetic sets together (BENCHMARKS.md "adaptive image widths").
    collision_tolerance: how deep (m) one placed object's solid may reach into another's
    (``solids``: interior points read in the other's signed-distance volume; annotated real
    scenes reach 2.7 mm, BENCHMARKS.md); deeper successors are pruned before they are scored.
    stack_on_tops: also hypothesise objects resting on observed horizontal tops (another object's
    lid or box top; they have places of their own in the grid budget and the root cull, so the
    hypotheses on the table are those of a set-up without it). On since 2026-12-20: with w = 10
    the real frames' YCB-V 2 potted meat can, on the sugar box, is found (11 of 14 objects against
    10); on 30 synthetic side views, where nothing is stacked, it costs 2 of 109 objects (a large
    marker laid on an observed top is cheaper than its true pose), on 10 top-down views nothing
    (BENCHMARKS.md).
    max_hypotheses: the most grid hypotheses resting on the table that go on to ICP (per model and
    resting pose, those whose footprint holds the most observed points); with ``stack_on_tops``
    those on observed tops have RAISED_SHARE (a quarter) of it besides. A cut from the time limit
    (2,000 per second) was taken out: at 10 s on the real frames it saved < 2 s, lost an object.
    polish: after the root cull, refine each survivor again by a wider 6-DoF ICP (25 iterations,
    3/4 of a grid and of a yaw step, twice max_tilt_deg) at the search's width, keeping whichever
    of its two poses costs less alone (hypotheses._polish); needs icp and a 6-DoF set-up.

    RANSAC-Tree ("ransac-tree", thesis ch. 6; estimation.ransac_tree) and its greedy baseline
    ("ransac-greedy": each object's candidate cheapest alone): 6-DoF candidates from
    correspondences instead of the grid (grid, ICP and resting-pose settings unused).
    ransac_batch: candidates added per object and episode (the thesis's l); ransac_trials:
    triplets drawn per batch; ransac_inlier_distance: a match agrees with a pose within this (m);
    ransac_episodes: the most episodes (None: until the time limit, or until two rounds in which
    RANSAC gave no new candidate for any object; with no limit at all, 3 per object); w_decrement: w falls by this per episode
    (at least 1; once there is an answer an episode has half the time and expansions left, and
    one that runs out of them raises w by this, at most w); contact: the thesis's DAG variant (a new object may hide placed ones), else
    the monotone tree; seed: the random draws (a run with the same seed, and no time limit
    reached, is reproducible); geometric: the correspondence source when none are given,
    "ppf" (point pair features voted per scene point) or "fpfh" (descriptors.py);
    geometric_poses (off): with "ppf", each object's second batch (its first turn of densification,
    after the first search) also holds the votes' distinct clustered poses (ransac.distinct_poses, at most
    geometric_source.PPF_POSE_CANDIDATES = 400 per model) rendered alone, the ``ransac_batch``
    cheapest by the depth fitness kept, as a learner's candidates would be (not counted by the
    PAC bound); geometric_edge_support (0.4; 0: off): of those, only the poses with at least this
    share of their silhouette's decided ring pixels where the scene falls away compete for the
    batch (estimation.silhouette: a pose laid on a larger surface, which runs on past its
    silhouette, is not kept); 0.4 chosen on the real frames' PPF poses (BENCHMARKS.md,
    "Silhouette edge support").
    geometric_matches: matches kept per model from the geometric source (None: its default, 100
    for "ppf", 300 for "fpfh").
    ransac_icp: each batch's proposals are also refined by a local 6-DoF ICP against the frame
    (estimation.ransac.icp_refined) and both compete for the batch by fitness.
    grid_candidates: the grid set-up C-PERCH searches (resting poses on the table and on observed
    tops, ICP, the root cull and polish) also gives each object candidates, before the first
    search: its ``grid_candidates`` cheapest alone and as many best-fitting on their unhidden
    part (estimation.grid_candidates), a learner's candidates to the tree (not counted by the PAC
    bound); 0: off; None (default, "auto"): 10 with the geometric source (no correspondences
    given), 0 with given correspondences (GRID_CANDIDATES_AUTO). It places objects the geometric
    matches miss (LM-O's can: no RANSAC candidate) and costs the grid set-up's time. Chosen on
    the real frames (11 of 14 against 10) and 30 stacked scenes (PPF matches 0.827 against 0.769;
    drawn 50 %-inlier matches 0.952 with it against 1.000 without, hence off when matches are
    given; BENCHMARKS.md, "Grid candidates for RANSAC-Tree").
    edge_search: how each episode searches the tree: "mha" (default: Focal-MHA* at w, every
    successor batch of an expanded state scored given its objects), "aee" (ESP* + AEE*: edges at
    their cost alone, scored given the placed objects only where the search needs to know they hold,
    estimation.edge_existence) or "lazy-wa" (its baseline, Lazy WA* at w = 1); existence_slack: an
    edge exists for "aee"/"lazy-wa" when its cost given the placed objects is at most its cost
    alone plus this. ransac_collisions (off): prune successors whose solid reaches over
    ``collision_tolerance`` into a placed one's, as C-PERCH always does: physically possible
    answers, measured no better (30 stacked scenes 0.817 against 0.837, a wrong pose placed first
    blocks a right one; real frames 10 against 11; BENCHMARKS.md "Collisions in RANSAC-Tree's tree").
    """

    method: str = "cperch"
    w: float | None = None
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
    anytime: bool = True
    reorder: bool = True
    search_variant: str = "focal"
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
    max_lift: float = 0.02
    max_tilt_deg: float = 10.0
    root_keep: int | None = 300
    pre_render_keep: int | str | None = None
    search_width: int | str | None = "auto"
    cull_width: int | str | None = "auto"
    stack_on_tops: bool = True
    polish: bool = True
    ransac_batch: int = 10
    ransac_trials: int = 500
    ransac_inlier_distance: float = 0.01
    ransac_episodes: int | None = None
    w_decrement: float = 0.5
    contact: bool = True
    seed: int = 0
    geometric: str = "ppf"
    geometric_poses: bool = False
    geometric_edge_support: float = 0.4
    geometric_matches: int | None = None
    ransac_icp: bool = False
    grid_candidates: int | None = None
    edge_search: str = "mha"
    existence_slack: float = 0.05
    ransac_collisions: bool = False
    keep_planar: bool | None = None

    def __post_init__(self) -> None:
        if self.w is None:
            self.w = 10.0

    def validate(self) -> None:
        _check_whole_numbers(self)
        if self.method not in METHODS:
            raise InputError("method", f"must be one of {METHODS}, got {self.method!r}")
        if not self.w >= 1:
            raise InputError("w", f"must be >= 1, got {self.w}")
        if not 0.002 <= self.grid_step <= 0.2:
            raise InputError("grid_step", f"must be between 2 mm and 20 cm (in metres), got {self.grid_step}")
        if not 1 <= self.yaw_step_deg <= 180:
            raise InputError("yaw_step_deg", f"must be between 1 and 180 degrees, got {self.yaw_step_deg}")
        if not (self.alpha >= 0 and self.null_cost >= 0):  # edge costs are never negative (the searches, reorder.py)
            raise InputError("alpha" if not self.alpha >= 0 else "null_cost", "must be >= 0")
        if self.time_limit is not None and self.time_limit <= 0:
            raise InputError("time_limit", "must be positive")
        p = self.pre_render_keep
        if not (p is None or p == "auto" or (isinstance(p, int) and not isinstance(p, bool) and p >= 1)):
            raise InputError("pre_render_keep", f"must be a whole number >= 1, 'auto' or None, got {p!r}")
        for f in ("scoring_width", "search_width", "cull_width"):
            v = getattr(self, f)
            if f != "scoring_width" and v == "auto":
                continue
            if v is not None and not (isinstance(v, int) and 16 <= v <= 4096):
                also = ' or "auto"' if f != "scoring_width" else ""
                raise InputError(f, f"must be a whole number of pixels between 16 and 4096{also}, got {v!r}")
        for f, auto in (("ransac_collisions", ""), ("keep_planar", " or None (auto)")):
            v = getattr(self, f)
            if not isinstance(v, bool) and not (auto and v is None):
                raise InputError(f, f"must be true or false{auto}, got {v!r}")
        if not 0.0005 <= self.ransac_inlier_distance <= 0.2:
            raise InputError("ransac_inlier_distance", f"must be between 0.5 mm and 20 cm (in metres), got {self.ransac_inlier_distance}")
        if self.geometric not in ("ppf", "fpfh"):
            raise InputError("geometric", f"must be 'ppf' or 'fpfh', got {self.geometric!r}")
        ges = self.geometric_edge_support
        if not (isinstance(ges, (int, float)) and not isinstance(ges, bool) and 0 <= ges <= 1):
            raise InputError("geometric_edge_support", f"must be between 0 and 1, got {ges!r}")
        if self.search_variant not in SEARCH_VARIANTS:
            raise InputError("search_variant", f"must be one of {SEARCH_VARIANTS}, got {self.search_variant!r}")
        if self.edge_search not in EDGE_SEARCHES:
            raise InputError("edge_search", f"must be one of {EDGE_SEARCHES}, got {self.edge_search!r}")
        if not 0 <= self.existence_slack <= 2:
            raise InputError("existence_slack", f"must be between 0 and 2, got {self.existence_slack}")
        if not self.w_decrement >= 0:
            raise InputError("w_decrement", f"must be >= 0, got {self.w_decrement}")
        if self.method == "d2p" and not self.detections:
            raise InputError("detections", "D2P needs detections (label, box, confidence)")

    def shown(self, counts: dict) -> np.ndarray:
        """(N,) whether each scored placement shows enough of itself to be placed: unhidden
        pixels (n_r) at least ``min_visible`` of its drawn ones, and 8."""
        return counts["n_r"] >= np.maximum(8, self.min_visible * counts["n_drawn"])

    @property
    def pre_render_budget(self) -> int | None:
        """What ``pre_render_keep`` means for this configuration (None: no cut)."""
        if self.pre_render_keep != "auto":
            return self.pre_render_keep
        short = self.time_limit is not None and self.time_limit <= SHORT_TIME_LIMIT
        return 4 * self.root_keep if short and self.root_keep is not None else None

    @property
    def clutter_mode(self) -> bool:
        return self.method == "cperch" or (self.method in ("d2p", "greedy", "bficp", *RANSAC_METHODS) and self.clutter)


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
    ``estimator.dive``, is returned).
    bound: proven factor: cost <= bound x the cost of the cheapest complete scene of the tree as
    the search left it, where each placement costs its grid-pose cost, or its refined (ICP) cost
    where the search evaluated that lazy edge (inf when unknown). It is not a bound over refined
    poses the search never evaluated: lazy estimates are the grid-pose costs, an upper bound of
    the refined cost (tests/estimation check it by exhaustive enumeration of that tree).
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
