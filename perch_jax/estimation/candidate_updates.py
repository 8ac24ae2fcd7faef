"""RANSAC-Tree's UPDATECANDIDATEPOSES (thesis Alg. 5): an object's turn of new candidates.

:class:`CandidateUpdates` holds what a turn draws on: each model's
:class:`~perch_jax.estimation.ransac.CandidateSource` (its matches, given or the geometric
source's, :mod:`~perch_jax.estimation.geometric_source`, computed at the model's first turn,
at set-up) and PPF's voted poses waiting for their turn (``cfg.geometric_poses``).
"""

from __future__ import annotations

import numpy as np

from perch_jax.errors import InputError
from perch_jax.estimation.geometric_source import GeometricMatches, given_correspondences, ppf_pose_batch
from perch_jax.estimation.ransac import CandidateSource, icp_refined
from perch_jax.estimation.silhouette import admit_by_support

__all__ = ["CandidateUpdates"]


class CandidateUpdates:
    """The turns of new candidates of ``tree`` (a RansacTree on ``frame``'s ``scene``).

    ``sources``: {model: CandidateSource} as they stand; ``unmatched``: the models whose
    geometric matches are not computed yet (none with given ``correspondences``)."""

    def __init__(self, tree, frame, scene: str, cfg, rng, correspondences=None):
        self.tree, self.frame, self.scene, self.cfg, self.rng = tree, frame, scene, cfg, rng
        self.geo = GeometricMatches(frame, cfg) if correspondences is None else None
        corr = {} if self.geo is not None else given_correspondences(frame, correspondences)
        self.sources = {m: CandidateSource(c, cfg, rng, frame.unique[m].diameter) for m, c in corr.items()}
        self.unmatched = set(frame.unique) if self.geo is not None else set()
        self.voted: dict = {}  # model -> its PPF voted poses (R, 4, 4)
        self.pending: set = set()  # models whose PPF poses wait for their turn (after the first batches)
        self.edge_supported = admit_by_support(frame.scorer, scene, cfg.geometric_edge_support)  # PPF poses the scene ends around

    def has_turns(self, model: str) -> bool:
        return model in self.sources or model in self.unmatched

    def source_of(self, model: str) -> CandidateSource | None:
        """The model's CandidateSource, its geometric matches computed on the first ask (the
        model's first turn, at set-up); None when it has no matches."""
        if model in self.unmatched:
            self.unmatched.discard(model)
            try:
                c, self.voted[model] = self.geo.matches(model)
            except InputError as e:  # too few scene points for the source: the model's other candidates only
                if e.field != "scene_points":
                    raise
                self.frame.say(f"{model}: no geometric matches: {e.message}")
                return None
            self.sources[model] = CandidateSource(c, self.cfg, self.rng, self.frame.unique[model].diameter)
        return self.sources.get(model)

    def turn(self, model: str) -> int:
        """A turn of ``model``: its next batches of PPF and RANSAC candidates; returns how many
        candidates it added."""
        tree, cfg, frame = self.tree, self.cfg, self.frame
        src = self.source_of(model)
        if src is None:
            return 0
        batches = []
        if model in self.pending:
            # with its first RANSAC densification, not instead of it: the votes' distinct poses (a
            # learner's candidates, not counted by Eq. 6.1) rendered alone, the ransac_batch
            # cheapest kept; after the first search, so that a frame of many models has an answer
            # from the RANSAC candidates first
            self.pending.discard(model)
            P = np.array([p for p in ppf_pose_batch(frame.unique[model], self.voted[model]) if src.is_new(p, [])]).reshape(-1, 4, 4)
            batches.append(tree.add(model, P, "ppf", keep=cfg.ransac_batch, admit=self.edge_supported))
        P = src.propose(4 * cfg.ransac_batch)
        if cfg.ransac_icp and len(P):  # each proposal and its ICP-refined pose compete by fitness
            P = np.concatenate([P, icp_refined(frame.scorer, self.scene, model, P, frame.T_ct, frame.unique[model].diameter)])
        batches.append(tree.add(model, P, "ransac", keep=cfg.ransac_batch))
        for cs in filter(None, batches):
            src.keep(cs.poses)
        return sum(len(cs.poses) for cs in batches if cs is not None)
