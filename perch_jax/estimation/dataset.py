"""Estimating an image of a BOP dataset: its models loaded once, its answer as BOP result rows."""

from __future__ import annotations

import time

import numpy as np

from perch_jax.data.bop import BopDataset, Estimate
from perch_jax.estimation.estimator import estimate


def estimate_image(
    ds: BopDataset, scene_id: int, im_id: int, obj_ids: list[int], cfg, mask=None, progress=None, scorer=None, on_incumbent=None, **table
):
    """Estimate ``obj_ids`` (repeat an id for replicates) in one image. Returns (Result, [Estimate], seconds).

    Each estimate's BOP score is 1 / (1 + its edge cost) (0 for a non-finite cost); its time is
    the whole image's. ``table`` takes :func:`~perch_jax.estimation.estimator.estimate`'s
    ``camera_from_table`` and ``up``; ``scorer`` is the Scorer to use (a new one by default);
    ``on_incumbent`` as in ``estimate``.
    """
    models = {}
    for oid in obj_ids:
        if oid not in models:
            models[oid] = ds.load_model(oid)
    objs = [models[o] for o in obj_ids]
    t0 = time.perf_counter()
    res = estimate(
        ds.observation(scene_id, im_id), objs, cfg, mask=mask, progress=progress, scorer=scorer, on_incumbent=on_incumbent, **table
    )
    dt = time.perf_counter() - t0
    by_name = {m.name: oid for oid, m in models.items()}
    ests = [
        Estimate(scene_id, im_id, by_name[o.model], float(1.0 / (1.0 + max(o.cost, 0.0))) if np.isfinite(o.cost) else 0.0, o.pose, dt)
        for o in res.objects
    ]
    return res, ests, dt


def warm_up(root, cfg) -> float:
    """Estimate every image of the BOP dataset at ``root`` with ``cfg`` (its ground truth's
    objects), discarding the answers: the scorer's programs get compiled for the shapes such
    images meet, as in a service that has served other frames. Returns the seconds it took."""
    t0 = time.perf_counter()
    ds = BopDataset(root)
    for s in ds.scene_ids():
        for i in ds.image_ids(s):
            estimate_image(ds, s, i, [g.obj_id for g in ds.ground_truth(s, i)], cfg)
    return time.perf_counter() - t0
