"""RANSAC-Tree's correspondences: the client's, or the geometric source's per model on demand.

The geometric source (``cfg.geometric``: PPF, or FPFH) matches each model to the frame's object
points (the depth above the table) with no training: the dearest part of RANSAC-Tree's set-up
(PPF: 22-32 s of the 8-model LM-O frame's 46-73 s on 2 cores, BENCHMARKS.md "Collisions in
RANSAC-Tree's tree"). :class:`GeometricMatches` computes a model's matches when first asked for
(``candidate_updates``: at set-up), each model from its own generator. Computing them later, at
the model's first turn after the first search, was measured and dropped (BENCHMARKS.md,
"RANSAC-Tree: turns by need and in time").
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from perch_jax.errors import InputError
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.correspondences import Correspondences
from perch_jax.estimation.ransac import distinct_poses

__all__ = ["GeometricMatches", "given_correspondences", "ppf_pose_batch", "ppf_reference_step"]

MAX_PPF_REFERENCES = 2000  # per model and frame (see ppf_reference_step)
PPF_POSE_CANDIDATES = 400  # distinct PPF poses rendered per model with cfg.geometric_poses


def ppf_pose_batch(model, voted: np.ndarray) -> np.ndarray:
    """(K, 4, 4) the distinct ones of a model's PPF voted poses (R, 4, 4), best first, at most
    PPF_POSE_CANDIDATES: what ``geometric_poses`` renders for the model's PPF batch."""
    if len(voted) == 0:
        return np.zeros((0, 4, 4))
    return voted[distinct_poses(voted, model.mesh.bounding_box.centroid, model.diameter, limit=PPF_POSE_CANDIDATES)]


def ppf_reference_step(voxels: int) -> int:
    """PPF's ref_step for a frame of ``voxels`` occupied scene voxels (on the model's grid): every
    5th voxel a reference, at most MAX_PPF_REFERENCES in a large workspace (the votes grow with
    the references, the pose clustering with their square). A budget over the frame's models
    (1000 per model on the 8-model LM-O frame) cut its set-up from 37 to 28 s but left 1 RANSAC
    candidate where 2000 gave 5, and no object found (BENCHMARKS.md, "PPF's distinct poses")."""
    return max(5, math.ceil(voxels / MAX_PPF_REFERENCES))


class GeometricMatches:
    """The geometric source on a prepared frame's object points: ``matches(name)`` is
    (Correspondences, (R, 4, 4) PPF voted poses best first, empty for FPFH), computed once.

    Each model draws from its own generator, seeded by ``cfg.seed`` and the model's name, so a
    model's matches do not depend on when, or after which others, they were asked for."""

    def __init__(self, frame, cfg: EstimatorConfig):
        cam = frame.pre.observation.camera
        depth = frame.pre.observation.depth
        self.points = cam.backproject(depth)[depth > 0]
        if len(self.points) < 3:
            raise InputError("depth", "no object points above the table to match models to")
        self.frame, self.cfg = frame, cfg
        self._got: dict[str, tuple[Correspondences, np.ndarray]] = {}

    def matches(self, name: str) -> tuple[Correspondences, np.ndarray]:
        got = self._got.get(name)
        if got is None:
            from perch_jax.estimation import descriptors, ppf

            cfg, m = self.cfg, self.frame.unique[name]
            rng = np.random.default_rng([cfg.seed, zlib.crc32(name.encode())])
            many = {} if cfg.geometric_matches is None else {"max_matches": cfg.geometric_matches}
            if cfg.geometric == "fpfh":
                got = (descriptors.geometric(m, self.points, rng=rng, **many), np.zeros((0, 4, 4)))
            else:
                step = ppf_reference_step(len(descriptors.voxel_down(self.points, ppf.PPF_VOXEL * m.diameter)))
                corr, voted, _ = ppf.ppf_with_poses(m, self.points, ref_step=step, rng=rng, **many)
                got = (corr, voted)
            self._got[name] = got
        return got


def given_correspondences(frame, correspondences) -> dict[str, Correspondences]:
    """{model: Correspondences} of the client's matches (a dict or a list), checked."""
    items = correspondences.values() if isinstance(correspondences, dict) else correspondences
    out = {}
    for c in items:
        if not isinstance(c, Correspondences):
            raise InputError("correspondences", f"expected Correspondences, got {type(c).__name__}")
        if c.model not in frame.unique:
            raise InputError("correspondences.model", f"unknown model {c.model!r}")
        out[c.model] = c
    return out
