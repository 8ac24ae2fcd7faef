"""RANSAC-Tree's UPDATECANDIDATEPOSES (thesis Alg. 5): an object's turn of new candidates.

:class:`CandidateUpdates` holds what a turn draws on: each model's
:class:`~perch_jax.estimation.ransac.CandidateSource` (its matches, given or the geometric
source's, :mod:`~perch_jax.estimation.geometric_source`, computed at set-up) and PPF's voted
poses waiting for their turn (``cfg.geometric_poses``).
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

    ``sources``: {model: CandidateSource}, every model's matches (the client's, or the geometric
    source's, computed here: a model the source cannot match has none, and only its other
    candidates); ``voted``: {model: (R, 4, 4) its PPF voted poses}; ``pending``: the models
    whose PPF poses wait for their turn (``cfg.geometric_poses``, after :meth:`setup`)."""

    def __init__(self, tree, frame, scene: str, cfg, rng, correspondences=None):
        self.tree, self.frame, self.scene, self.cfg = tree, frame, scene, cfg
        self.voted: dict = {}
        if correspondences is None:
            geo, corr = GeometricMatches(frame, cfg), {}
            for m in frame.unique:
                try:
                    corr[m], self.voted[m] = geo.matches(m)
                except InputError as e:  # too few scene points for the source: the model's other candidates only
                    if e.field != "scene_points":
                        raise
                    frame.say(f"{m}: no geometric matches: {e.message}")
        else:
            corr = given_correspondences(frame, correspondences)
        self.sources = {m: CandidateSource(c, cfg, rng, frame.unique[m].diameter) for m, c in corr.items()}
        self.pending: set = set()
        self.edge_supported = admit_by_support(frame.scorer, scene, cfg.geometric_edge_support)  # PPF poses the scene ends around

    def setup(self) -> None:
        """The set-up's batches: a first turn of every model; then PPF's voted poses wait for
        each model's next turn (``cfg.geometric_poses``)."""
        for model in self.tree.counts:
            self.turn(model)
        if self.cfg.geometric_poses:
            self.pending.update(self.voted)

    def has_turns(self, model: str) -> bool:
        return model in self.sources

    def turn(self, model: str) -> int:
        """A turn of ``model``: its next batches of PPF and RANSAC candidates; returns how many
        candidates it added."""
        tree, cfg, frame = self.tree, self.cfg, self.frame
        src = self.sources.get(model)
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
