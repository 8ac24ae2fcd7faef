"""The scorer's plain-data interface: what a request holds and what a result returns.

These types cross every boundary of the scorer -- in process, and (through the service) over
HTTP -- so they hold numpy arrays and Python numbers only, no JAX type.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np

from perch_jax.errors import InputError


@dataclasses.dataclass(frozen=True)
class Placement:
    """An object placed in a scene: a model id and a (4, 4) camera-from-model pose (metres)."""

    model_id: str
    pose: tuple  # 16 floats, row-major

    @classmethod
    def of(cls, model_id: str, pose) -> Placement:
        p = np.asarray(pose, dtype=np.float64).reshape(-1)
        if p.size != 16 or not np.all(np.isfinite(p)):
            raise InputError("pose", "must be 16 finite numbers (a row-major 4x4 camera-from-model transform)")
        return cls(str(model_id), tuple(float(x) for x in p))

    @property
    def matrix(self) -> np.ndarray:
        return np.asarray(self.pose, dtype=np.float64).reshape(4, 4)


@dataclasses.dataclass
class ScoreRequest:
    """Candidates to add to a parent scene.

    Attributes:
      scene: an observed-scene handle from :meth:`Scorer.add_scene`.
      model_ids: one model id per candidate (or one id for all).
      poses: (B, 4, 4) camera-from-model poses (metres).
      parent: the partial scene the candidates are added to (Placements, nearest first is fine:
        order does not matter for its depth).
      clutter: C-PERCH mode: observed points in front of a candidate count as clutter and occlude it.
      residual: also count the parent's residual set U that each candidate explains (needed for the
        last level of the tree in PERCH mode).
    """

    scene: str
    model_ids: object
    poses: object
    parent: list = dataclasses.field(default_factory=list)
    clutter: bool = False
    residual: bool = False


@dataclasses.dataclass
class ScoreResult:
    """Per-candidate cost terms (numpy arrays of length B) and request statistics."""

    counts: dict
    residual: np.ndarray | None
    n_observed: int
    window_exact: bool
    stats: dict

    def __len__(self) -> int:
        return len(self.counts["j_r"])

    def cost(self, *, alpha: float | None = None, normalize: bool = False, residual: bool = False) -> np.ndarray:
        """Edge cost per candidate (Eq. 3.5; 4.2 with ``alpha``; Sec. 4.5.3 when normalised).

        PERCH: dJ_r + dJ_o (+ the residual at the last level). C-PERCH (``alpha`` given): dJ_o +
        dJ_r + alpha |dC|. Normalised: dJ_r / |dR|C|, dJ_o / |I n V|, alpha |dC| / |dR| and the
        residual / |I|, so that each term lies in [0, 1] whatever the object's size or distance.
        """
        return edge_cost(
            self.counts, alpha=alpha, normalize=normalize, residual=self.residual if residual else None, n_observed=self.n_observed
        )

    def occludes(self, tolerance_px: int = 0) -> np.ndarray:
        """Candidates that would hide more than ``tolerance_px`` pixels of the parent (non-monotone)."""
        return self.counts["n_occluding"] > tolerance_px


def edge_cost(counts: dict, *, alpha=None, normalize=False, residual=None, n_observed=1) -> np.ndarray:
    """Compose cost terms from counts (see ScoreResult.cost)."""
    jr = counts["j_r"].astype(np.float64)
    jo = counts["j_o"].astype(np.float64)
    if normalize:
        jr = jr / np.maximum(counts["n_r"], 1)
        jo = jo / np.maximum(counts["n_o"], 1)
    c = jr + jo
    if alpha is not None:
        cl = counts["n_clutter"].astype(np.float64)
        c = c + alpha * (cl / np.maximum(counts["n_visible"], 1) if normalize else cl)
    if residual is not None:
        res = np.asarray(residual, np.float64)
        c = c + (res / max(n_observed, 1) if normalize else res)
    return c


def pose_key(pose) -> str:
    """A short stable key for a pose (used by caches and logs)."""
    return hashlib.blake2s(np.asarray(pose, np.float64).tobytes(), digest_size=8).hexdigest()
