"""RANSAC pose candidates from correspondences, and the PAC bound of Eq. 6.1 (thesis ch. 6).

Each candidate is the least-squares rigid transform (Kabsch) of three distinct matches drawn
uniformly at random, independently across candidates. ``t`` candidates of an object contain
one made of three inliers with probability 1 - (1 - q)^t, q the chance that a triplet is all
inliers; over objects (union bound) every object has such a candidate with probability at least

    p >= 1 - sum_i (1 - q_i)^t_i        (Eq. 6.1 with q_i = r_i^3; pac_bound)

The thesis takes q = r^3 (draws with replacement); three *distinct* draws have q = C(k,3)/C(n,3),
a little less, and pac_bound computes that exact version when given the number of matches. The
thesis reads p as the probability that the optimal scene is among the tree's: the bound is over
the *candidates* (an all-inlier triplet gives the true pose up to the matches' noise); the
search's answer is that scene only if the search is exact and the cost prefers the truth.
"""

from __future__ import annotations

import math

import numpy as np

from perch_jax.errors import InputError
from perch_jax.estimation.config import EstimatorConfig
from perch_jax.estimation.correspondences import Correspondences

__all__ = ["CandidateSource", "distinct_poses", "kabsch", "pac_bound", "ransac_candidates", "rotation_angle"]


def kabsch(P: np.ndarray, Q: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(B, 4, 4) rigid transforms T minimising sum w |T p - q|^2 over each batch's point pairs.

    Args: P, Q (B, k, 3) corresponding points; ``weights`` (B, k) (0/1 picks a subset of each
    batch's pairs; None: all weigh 1), at least 3 pairs of non-zero weight per batch. Degenerate
    sets (collinear) give some minimiser (the SVD's)."""
    if weights is None:
        cp, cq = P.mean(1, keepdims=True), Q.mean(1, keepdims=True)
        H = np.einsum("bki,bkj->bij", P - cp, Q - cq)
    else:
        w = weights / weights.sum(1, keepdims=True)
        cp, cq = np.einsum("bk,bki->bi", w, P)[:, None], np.einsum("bk,bki->bi", w, Q)[:, None]
        H = np.einsum("bk,bki,bkj->bij", w, P - cp, Q - cq)
    U, _, Vt = np.linalg.svd(H)
    V, Ut = Vt.transpose(0, 2, 1), U.transpose(0, 2, 1)
    D = np.tile(np.eye(3), (len(P), 1, 1))
    D[:, 2, 2] = np.sign(np.linalg.det(V @ Ut))  # a rotation, not a reflection
    R = V @ D @ Ut
    T = np.tile(np.eye(4), (len(P), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = cq[:, 0] - np.einsum("bij,bj->bi", R, cp[:, 0])
    return T


def ransac_candidates(corr: Correspondences, t: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``t`` candidate poses ((t, 4, 4) camera-from-model) of ``corr``'s model, each from three
    distinct matches drawn uniformly, and (t, 3) the indices of those matches."""
    n = len(corr)
    if n < 3:
        raise InputError("correspondences", f"RANSAC needs at least 3 matches, got {n}")
    if t < 1:
        raise InputError("t", f"must be at least 1, got {t}")
    idx = np.argsort(rng.random((t, n)), axis=1)[:, :3]
    return kabsch(corr.model_points[idx], corr.scene_points[idx]), idx


def triplet_inlier_probability(inlier_ratio: float, n_matches: int | None = None) -> float:
    """The chance that a candidate's three matches are all inliers: r^3 as in Eq. 6.1 (draws
    with replacement), or, given the number of matches n, C(k, 3) / C(n, 3) with k = round(r n)
    inliers: what ransac_candidates' three distinct draws have (a little below r^3)."""
    if n_matches is None:
        return float(inlier_ratio) ** 3
    n = int(n_matches)
    k = int(round(inlier_ratio * n))
    return 0.0 if k < 3 else (k * (k - 1) * (k - 2)) / (n * (n - 1) * (n - 2))


def pac_bound(inlier_ratios, candidates, n_matches=None) -> float:
    """Eq. 6.1: 1 - sum_i (1 - q_i)^t_i, clipped at 0: a lower bound on the probability that every
    object has a candidate made of three inliers, for objects with inlier ratios r_i and t_i
    candidates; q_i = r_i^3 (the thesis), or with ``n_matches`` (per object) the exact chance of
    three distinct draws (triplet_inlier_probability), for which the bound holds for
    ransac_candidates exactly."""
    r = np.atleast_1d(np.asarray(inlier_ratios, np.float64))
    if np.any((r < 0) | (r > 1)):
        raise InputError("inlier_ratios", "must be in [0, 1]")
    t = np.broadcast_to(np.asarray(candidates, np.float64), r.shape)
    n = [None] * len(r) if n_matches is None else np.broadcast_to(np.asarray(n_matches), r.shape)
    q = np.array([triplet_inlier_probability(ri, ni) for ri, ni in zip(r, n)])
    return float(max(0.0, 1.0 - np.sum((1.0 - q) ** t)))


def pac_of(counts, sources: dict) -> dict:
    """Eq. 6.1 for the candidates as they stand (``counts``: {model: objects}, ``sources``:
    {model: CandidateSource}): per model replicated n times, its triplets count
    once per replicate (the union bound runs over objects).

    ``bound``: 1 - sum_i (1 - q_i)^t_i with q_i the exact chance that three distinct matches are
    inliers (ransac.triplet_inlier_probability), t_i the triplets drawn so far: a lower bound on
    the probability that every object had a triplet of inliers among them, when the matches'
    inlier ratios are the ``inlier_ratios`` used (known for drawn matches, else estimated as the
    largest consensus share seen, ``estimated``). It is not the probability that the answer is
    right: a triplet of inliers gives the true pose up to the matches' noise, which becomes a
    candidate when it ranks among the batch's best by consensus and fitness; the answer is that
    scene when, besides, the search is exact (w = 1) and the cost prefers the truth. Models with
    given candidates only (no matches) are left out.
    """
    r, t, n, est = [], [], [], False
    for model, count in counts.items():
        src = sources.get(model)
        if src is None:
            continue
        est |= src.corr.inlier_ratio is None
        for _ in range(count):
            r.append(min(1.0, src.inlier_ratio))
            t.append(src.trials)
            n.append(len(src.corr))
    if not r:
        return {"bound": None, "inlier_ratios": {}, "trials": {}, "estimated": False}
    return {
        "bound": pac_bound(r, t, n),
        "inlier_ratios": {m: round(s.inlier_ratio, 4) for m, s in sources.items()},
        "trials": {m: s.trials for m, s in sources.items()},
        "estimated": bool(est),
    }


def rotation_angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """(N,) angles (rad) between rotations Ra (N, 3, 3) and Rb (3, 3) or (N, 3, 3)."""
    tr = np.einsum("nij,nij->n", Ra, np.broadcast_to(Rb, Ra.shape))
    return np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0))


class CandidateSource:
    """RANSAC pose candidates of one model from its correspondences (Alg. 5), batch by batch.

    ``trials`` counts every triplet drawn (the t of Eq. 6.1); ``best_consensus`` the largest
    consensus set seen, whose share of the matches is the inlier-ratio estimate when the matches'
    inlier ratio is unknown.
    """

    def __init__(self, corr: Correspondences, cfg: EstimatorConfig, rng: np.random.Generator, scale: float):
        if len(corr) < 3:
            raise InputError("correspondences", f"{corr.model}: RANSAC needs at least 3 matches, got {len(corr)}")
        self.corr, self.cfg, self.rng = corr, cfg, rng
        self.tau = cfg.ransac_inlier_distance
        self.dedupe = (0.1 * scale, math.radians(10.0))  # translation (m), rotation: one candidate per pose
        self.trials = 0
        self.best_consensus = 0
        self.kept = np.zeros((0, 4, 4))

    @property
    def inlier_ratio(self) -> float:
        r = self.corr.inlier_ratio
        return r if r is not None else self.best_consensus / len(self.corr)

    def propose(self, want: int) -> np.ndarray:
        """(M, 4, 4) camera-from-model poses, at most ``want``, distinct from each other and from
        the poses kept before (:meth:`keep`), best consensus first."""
        c, T = self.corr, self.cfg.ransac_trials
        M, S = c.model_points, c.scene_points
        n = len(c)
        idx = np.argsort(self.rng.random((T, n)), axis=1)[:, :3]
        self.trials += T
        dm = np.linalg.norm(M[idx] - M[idx[:, [1, 2, 0]]], axis=2)
        ds = np.linalg.norm(S[idx] - S[idx[:, [1, 2, 0]]], axis=2)
        rigid = np.all(np.abs(dm - ds) <= self.tau, axis=1)
        rigid &= np.min(dm, axis=1) > self.tau  # nearly coincident points fix no rotation
        if not rigid.any():
            return np.zeros((0, 4, 4))
        P = kabsch(M[idx[rigid]], S[idx[rigid]])
        P, support = self._refit(P)
        self.best_consensus = max(self.best_consensus, int(support.max()))
        order = np.argsort(-support, kind="stable")
        out: list[np.ndarray] = []
        for j in order:
            if support[j] < 3:
                break
            if self.is_new(P[j], out):
                out.append(P[j])
                if len(out) >= want:
                    break
        return np.array(out).reshape(-1, 4, 4)

    def _refit(self, P: np.ndarray):
        """Each pose refitted (Kabsch) on its consensus set; (poses, consensus sizes)."""
        M, S = self.corr.model_points, self.corr.scene_points
        for _ in range(2):
            X = np.einsum("bij,nj->bni", P[:, :3, :3], M) + P[:, None, :3, 3]
            inl = np.linalg.norm(X - S[None], axis=2) <= self.tau
            b = np.flatnonzero(inl.sum(1) >= 3)
            if len(b):
                P[b] = kabsch(np.broadcast_to(M, (len(b), *M.shape)), np.broadcast_to(S, (len(b), *S.shape)), inl[b].astype(np.float64))
        X = np.einsum("bij,nj->bni", P[:, :3, :3], M) + P[:, None, :3, 3]
        return P, (np.linalg.norm(X - S[None], axis=2) <= self.tau).sum(1)

    def is_new(self, pose: np.ndarray, batch: list) -> bool:
        """Whether ``pose`` (4, 4) is farther than the dedupe distances from every pose kept and
        every one of ``batch`` (poses about to be kept)."""
        dt, dr = self.dedupe
        for group in (self.kept, np.array(batch).reshape(-1, 4, 4)):
            if len(group) == 0:
                continue
            near = np.linalg.norm(group[:, :3, 3] - pose[:3, 3], axis=1) < dt
            if near.any() and np.any(rotation_angle(group[near][:, :3, :3], pose[:3, :3]) < dr):
                return False
        return True

    def keep(self, poses: np.ndarray) -> None:
        self.kept = np.concatenate([self.kept, np.asarray(poses).reshape(-1, 4, 4)])


def icp_refined(scorer, scene: str, model: str, poses: np.ndarray, camera_from_table: np.ndarray, diameter: float) -> np.ndarray:
    """(M, 4, 4) camera-from-model: ``poses`` each moved by the scorer's batched local 6-DoF ICP
    (projective point-to-plane, scoring.refine.icp_local_points) against the frame's observed
    points: pairs within 0.1 d, moves up to 0.15 d and 25 degrees about each axis, 12 iterations;
    a pose with under 10 pairs stays where it was. Meant for RANSAC poses near the truth but not
    on it; pairs with neighbouring objects can also pull a pose away (tests/estimation:
    one of three perturbed true poses ended a little worse; BENCHMARKS.md "ransac_icp")."""
    from perch_jax.estimation.icp import apply_6dof

    if len(poses) == 0:
        return poses
    T_ct = np.asarray(camera_from_table, np.float64)
    d, turn = float(diameter), math.radians(25.0)
    motion, matches, _ = scorer.refine_local_poses(
        scene, model, poses, T_ct, max_dist=0.1 * d, max_shift=0.15 * d, max_lift=0.15 * d, max_turn=turn, max_tilt=turn, iterations=12
    )
    return T_ct @ apply_6dof(np.linalg.inv(T_ct) @ np.asarray(poses, np.float64), motion, matches)


def distinct_poses(
    poses: np.ndarray, centre, diameter: float, *, limit: int | None = None, cluster: tuple[float, float] = (0.05, 20.0)
) -> np.ndarray:
    """(K,) int64 indices into ``poses`` (R, 4, 4) camera-from-model, ranked best first (as
    ppf.ppf_poses returns them): greedy non-maximum suppression in that order, a pose kept
    unless an earlier kept one puts the model point ``centre`` (3,) (m, model frame) within
    cluster[0] ``diameter`` of where it does and turns it by at most cluster[1] degrees (the
    relation of ppf.ppf_poses' clustering); at most ``limit`` (None: all distinct ones).

    The votes rank whole clusters of references, so the best poses are mostly a few large
    surfaces': of 18 objects of the stacked benchmark whose 100 best matches held no right one, 8
    had a right pose among the first 200 voted (ranks 40-197), and rendering 400 distinct poses
    put a right one among the 10 cheapest alone for 7 (BENCHMARKS.md, "PPF's distinct poses")."""
    T = np.asarray(poses, np.float64).reshape(-1, 4, 4)
    if limit is not None and limit < 1:
        raise InputError("limit", f"must be at least 1 or None, got {limit}")
    n = len(T)
    cen = T[:, :3, :3] @ np.asarray(centre, np.float64) + T[:, :3, 3]
    cos_max = 1.0 + 2.0 * np.cos(np.radians(float(cluster[1])))
    kept: list[int] = []
    free = np.ones(n, bool)
    for k in range(n):
        if not free[k]:
            continue
        kept.append(k)
        if limit is not None and len(kept) >= limit:
            break
        rest = slice(k + 1, n)
        d = cen[rest] - cen[k]
        near = np.einsum("ni,ni->n", d, d) < (float(cluster[0]) * diameter) ** 2
        near &= np.einsum("nij,ij->n", T[rest, :3, :3], T[k, :3, :3]) > cos_max
        free[rest] &= ~near
    return np.asarray(kept, np.int64)
