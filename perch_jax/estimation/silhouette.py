"""Silhouette edge support: does the scene end where a candidate's silhouette ends?

A pose that fits the observed surface can still be wrong in a way the explanation cost does not
see: a model laid on a larger surface (a box face on the side of an unmodelled vice, a can on a
cylinder of clutter) explains the points it covers as well as the true pose would, while the
scene's surface runs on past its silhouette at the same depth. Around a real, unoccluded object
the scene falls away at the silhouette (to the table, removed, to a surface behind it, or to a
sensor's shadow hole). Checking a pose hypothesis against the scene's depth edges is a common
verification step in model-based pose estimation; here it is one number per candidate, from its
memoised render.

For a candidate rendered at depth ``Z`` (inf where empty) the **ring** is the pixels just outside
its silhouette (one dilation step, 4-connected). At each ring pixel with observed depth ``z_o``
and ``z_r`` the least rendered depth among its 3 x 3 neighbours:

- *support*: no observed depth (``z_o <= 0``: the table, removed, or a hole) or ``z_o > z_r + tau``
  (the scene falls away behind the silhouette);
- *contradiction*: ``|z_o - z_r| <= tau`` (the surface runs on past the silhouette);
- *neutral*: ``z_o < z_r - tau`` (something in front: an occluder says nothing) or outside the image.

``support_share = support / (support + contradiction)``, 1.0 where the whole ring is neutral.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage as ndi

EDGE_TAU = 0.015  # m: a step smaller than this beside the silhouette counts as the same surface


def support_share(render: np.ndarray, origin: tuple[int, int], observed: np.ndarray, tau: float = EDGE_TAU) -> float:
    """The share of a silhouette's decided ring pixels where the scene falls away (module docstring).

    Args:
      render: (h, w) float32 rendered depth (m), inf where the candidate draws nothing.
      origin: (row, column) of ``render``'s top-left pixel in ``observed`` (may lie outside it).
      observed: (H, W) float32 observed depth at the same resolution, <= 0 where none.
      tau: depth step (m) below which the ring pixel counts as the candidate's surface continuing.
    Returns: a float in [0, 1]; 1.0 for a silhouette with no decided ring pixel (or none drawn).
    """
    H, W = observed.shape
    h, w = render.shape
    r0, c0 = int(origin[0]), int(origin[1])
    Z = np.full((H + 2, W + 2), np.inf, np.float32)  # one pixel of margin: the ring may touch the border
    rs, re = max(r0, 0), min(r0 + h, H)
    cs, ce = max(c0, 0), min(c0 + w, W)
    if rs >= re or cs >= ce:
        return 1.0
    Z[rs + 1 : re + 1, cs + 1 : ce + 1] = render[rs - r0 : re - r0, cs - c0 : ce - c0]
    drawn = np.isfinite(Z)
    rows, cols = np.flatnonzero(drawn.any(1)), np.flatnonzero(drawn.any(0))
    if len(rows) == 0:
        return 1.0
    win = np.s_[max(rows[0] - 1, 0) : rows[-1] + 2, max(cols[0] - 1, 0) : cols[-1] + 2]  # the silhouette and its ring
    inside = np.zeros_like(drawn)
    inside[1:-1, 1:-1] = True  # ring pixels outside the image are neutral
    Z, drawn, inside = Z[win], drawn[win], inside[win]
    ring = ndi.binary_dilation(drawn) & ~drawn & inside
    z_r = ndi.grey_erosion(Z, size=3)[ring]
    z_o = np.pad(observed.astype(np.float32), 1)[win][ring]
    support = (z_o <= 0) | (z_o > z_r + tau)
    contra = (z_o > 0) & (np.abs(z_o - z_r) <= tau)
    n = int(support.sum() + contra.sum())
    return float(support.sum()) / n if n else 1.0


def support_shares(scorer, cid: str, tau: float = EDGE_TAU) -> np.ndarray:
    """(N,) float64 support_share of every candidate of the scorer's candidate set ``cid``,
    against its scene's scoring depth, from the set's memoised renders (no rendering)."""
    c = scorer.candidates(cid)
    observed = scorer.scoring_depth(c["scene"])
    return np.array([support_share(*scorer.candidate_render(cid, i), observed, tau) for i in range(c["n"])], np.float64)


def admit_by_support(scorer, scene: str, threshold: float):
    """``admit(cid, i) -> bool`` for RansacTree.add: candidate i of set ``cid`` (of ``scene``)
    has a support_share of at least ``threshold`` (always True for a threshold of 0)."""
    observed = scorer.scoring_depth(scene)

    def admit(cid: str, i: int) -> bool:
        return threshold <= 0 or support_share(*scorer.candidate_render(cid, i), observed) >= threshold

    return admit
