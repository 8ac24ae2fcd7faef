"""Heuristics of the scene tree (thesis Sec. 3.4.2, Eq. 5.1), for Focal-MHA*'s inadmissible queues.

- ``h_depth``: objects still to place;
- ``h_overlap``: the share of observed points not yet explained by the placed objects;
- one heuristic per D2P detection (Eq. 5.1): 0 for a state whose last object is the detection's
  model within ``detection_radius`` of the detected points' centre on the table, else the 1-norm
  distance (infinite for other models).
"""

from __future__ import annotations

import math

import numpy as np

from perch_jax.estimation.config import parse_detection
from perch_jax.estimation.keys import key_of


def h_depth(tree, s) -> float:
    return float(tree.K - len(s))


def h_overlap(tree, s) -> float:
    got, prefix = 0, []
    for gid in s.gids:
        key = key_of(prefix)
        t = tree.terms.get((key, gid))
        if t is None and key in tree.batches:
            t = tree.grid_terms(key, gid)
        got += t.get("n_o", 0) if t else 0
        prefix.append(gid)
    return max(0.0, 1.0 - got / max(tree.n_obs, 1))


def detection_heuristics(tree) -> list:
    """One heuristic per detection at least ``detection_threshold`` confident with 5 observed points in its box."""
    cfg = tree.cfg
    out = []
    if not cfg.detections:
        return out
    full = tree.problem.pre.observation
    P = full.camera.backproject(full.depth)
    valid = full.depth > 0
    for d in cfg.detections:
        det = parse_detection(d)
        if det.confidence < cfg.detection_threshold:
            continue
        x0, y0, x1, y1 = (int(round(v)) for v in det.box)
        box = np.zeros_like(valid)
        box[max(0, y0) : max(0, y1), max(0, x0) : max(0, x1)] = True
        sel = valid & box
        if sel.sum() < 5:
            continue
        centre = tree.problem.to_table(P[sel]).mean(0)[:2]  # projected onto the support plane

        def h(s, label=det.label, p=centre):
            if not s.gids:
                return math.inf
            name, i = tree.gid_of[s.gids[-1]]
            if name != label or i < 0:
                return math.inf
            c = tree.cand[name]
            dist = abs(c["x"][i] - p[0]) + abs(c["y"][i] - p[1])  # the 1-norm, as in the thesis
            return 0.0 if dist <= cfg.detection_radius else dist

        out.append(h)
    return out
