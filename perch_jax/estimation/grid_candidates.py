"""The grid set-up as a candidate source for RANSAC-Tree (``cfg.grid_candidates``).

C-PERCH's hypotheses (:mod:`perch_jax.estimation.hypotheses`: resting poses on the table and on
observed tops x an x-y-yaw grid, ICP-refined, the root cull, the 6-DoF polish) are pose
candidates that need no correspondences: what a learner's candidates would be to RANSAC-Tree
(thesis ch. 6, "candidate poses from any learner"). Where the geometric correspondences find no
consistent triplet (LM-O's can and glue: no RANSAC candidate at all, BENCHMARKS.md), they are
the only poses of an object.
"""

from __future__ import annotations

import numpy as np

from perch_jax.errors import InputError
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.hypotheses import cheapest_and_best_fitting, root_costs
from perch_jax.estimation.problem import Frame, build

__all__ = ["grid_candidates"]


def grid_candidates(frame: Frame, cfg: EstimatorConfig, n: int) -> dict[str, np.ndarray]:
    """{model: (k, 4, 4) camera-from-model poses}: of each model's grid hypotheses after the
    root cull and polish (the set-up C-PERCH searches), the ``n`` cheapest alone against the frame
    (C-PERCH cost, normalised as configured) and the ``n`` that fit best on their unhidden part
    (the root cull's two rankings), so k <= 2n; a hypothesis that shows too little of itself to
    be a successor (``cfg.shown``) is not one. Cheapest first. The set-up's scenes and candidate
    sets are dropped from the scorer after. Every model is polished, whatever the time limit:
    with the polish cut for time (config.setup_deadline) LM-O's can lost its only right candidate
    (BENCHMARKS.md "A deadline for the polish")."""
    try:
        prob = build(frame, cfg, setup_end=None)
    except InputError as e:  # a model with no grid hypothesis: RANSAC-Tree goes on with its own candidates
        if e.field != "objects":
            raise
        frame.say(f"no grid candidates: {e.message}")
        return {}
    out = {}
    for name, c in prob.hyp.cand.items():
        cost, fit = root_costs(prob.scorer, c["cid"], cfg)
        idx = cheapest_and_best_fitting(cost, fit, np.flatnonzero(np.isfinite(cost)), n)
        idx = idx[np.argsort(cost[idx], kind="stable")]
        out[name] = np.asarray(c["camera"])[idx].reshape(-1, 4, 4)
        prob.scorer.drop_candidates(c["cid"])
    prob.scorer.drop_scene(prob.scene)
    return out
