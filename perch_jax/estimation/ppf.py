"""Point Pair Features (Drost, Ulrich, Navab, Ilic, CVPR 2010, "Model globally, match locally"):
model-to-scene matches and 6-DoF poses without training (thesis ch. 6; see also
:mod:`perch_jax.estimation.descriptors`, where the measurements are).

PPF, as built here. F(m1, m2) = (|d|, angle(n1, d), angle(n2, d), angle(n1, n2)), d = m2 - m1,
quantised by the voxel and by 2 pi / angle_bins (12 degrees by default); alpha is the angle about
+x of R1 d, R1 the rotation taking n1 to +x. The model: surface samples on a grid of
``PPF_VOXEL`` = 0.04 diameters, PCA normals turned to the faces' side, every ordered pair within
the diameter keyed by F. The scene: the same grid, PCA normals turned to the camera; every
``ref_step``-th point a reference r, paired with every ``partner_step``-th point within the
diameter; a pair votes for each model pair of its key, (model point m1, alpha bin of
alpha_s - alpha_m), in r's accumulator. r's peak (m, alpha) gives the match (m, r) and the pose
T = T_s^-1 R_x(alpha) T_m. Matches and poses are ranked by Drost's pose clustering done softly:
a pose scores the votes of all poses that put the model's centre within 0.05 diameters of where
it does and turn it by at most 20 degrees from it; ppf_poses also replaces each pose by its
cluster's vote-weighted mean. Vectorised: pair features from (references x scene points) dot
products; sparse keys by a dense (nd na^3) table and one np.bincount over all votes of a batch of
references; the keys of most pairs (a flat face's coplanar pairs share one key) as a circular
correlation along alpha, rfft, one complex matrix product per frequency, irfft: the same votes
(tested against loops), 3-4 times fewer scattered ones on boxes.

Measured on synthetic stacked scenes (3-5 YCB-V objects on a table with clutter, Kinect-like
depth noise, 640x480, the table's points removed; 3 scenes, 11 object instances): of the 100
best matches 0.27 were within 1.5 cm of the truth on average (up to 0.83; 0.44 counting the
shapes' symmetries: a box's turned poses match as well), of all the <= 400 0.07 (up to 0.30;
FPFH's ``geometric``, all its 300: 0.01). The best-ranked pose of ppf_poses was within ADD-S 0.1 diameter of the
truth for 8 of the 11 (within 0.01-0.04 diameter), RANSAC on the 100 best matches likewise; the
misses: a half-hidden sugar box (0.48 visible) and the scissors (thin: 0.64 and 0.01 visible).
Tried and measured worse or no better: grids of 0.05 and 0.06 diameters (the 100 best: 0.17 and
0.08 within 1.5 cm), 20 alpha bins, capping or dropping the keys of many pairs, sampling them
(unbiased, weighted), normals from a finer grid, smoothing the accumulator along alpha; pairing
with every 2nd scene point instead of every 4th (``partner_step``) gave 0.29 instead of 0.27 for
1.7 times the time.
Time per model and frame after the model is built (0.2-3.5 s, cached): 0.2-3.7 s of CPU, 1.4 s on
average, single-threaded numpy on a shared 2-core machine; over 1 s for the small objects, whose
finer grid holds more scene points (a 12.5 cm mug: a 5 mm grid, 918 references, 2021 model
points).
"""

from __future__ import annotations

import logging

import numpy as np

from perch_jax.errors import InputError
from perch_jax.estimation.correspondences import Correspondences
from perch_jax.estimation.descriptors import _cloud, _diameter_of, _dot, _mesh_key, _surface, estimate_normals, voxel_down

log = logging.getLogger("perch_jax.estimation.ppf")

__all__ = ["PPFModel", "ppf", "ppf_feature", "ppf_model", "ppf_poses", "ppf_with_poses"]

_PPF_CACHE: dict = {}  # model side of ppf(), per (mesh, voxel, angle_bins, ...): see ppf_model
PPF_VOXEL = 0.04  # default grid of ppf(), in model diameters (see the module docstring)
_VOTE_CELLS = 1 << 23  # accumulator cells per batch of scene references (64 MB of int64)


def ppf_feature(p1, n1, p2, n2) -> np.ndarray:
    """(..., 4) float64 point pair features F = (|d|, angle(n1, d), angle(n2, d), angle(n1, n2))
    of points p1, p2 (..., 3) (m) with unit normals n1, n2, d = p2 - p1; angles in [0, pi] (rad),
    those to a zero d pi / 2."""
    p1, n1, p2, n2 = (np.asarray(a, np.float64) for a in (p1, n1, p2, n2))
    d = p2 - p1
    dist = np.sqrt(_dot(d, d))
    u = d / np.where(dist > 0, dist, 1.0)[..., None]
    cos = np.stack([_dot(n1, u), _dot(n2, u), _dot(n1, n2)], -1)
    return np.concatenate([dist[..., None], np.arccos(np.clip(cos, -1.0, 1.0))], -1)


def _to_x(n: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations R with R n = +x for unit normals n (N, 3) (the shortest arc; a half
    turn about z for n = -x)."""
    n = np.asarray(n, np.float64)
    c = n[:, 0]
    vx = np.zeros((len(n), 3, 3))  # [v]_x of v = n x e_x = (0, n_z, -n_y)
    vx[:, 0, 1], vx[:, 0, 2] = n[:, 1], n[:, 2]
    vx[:, 1, 0], vx[:, 2, 0] = -n[:, 1], -n[:, 2]
    anti = c < -1.0 + 1e-9
    R = np.eye(3) + vx + (vx @ vx) / np.where(anti, 1.0, 1.0 + c)[:, None, None]
    R[anti] = np.diag([-1.0, -1.0, 1.0])
    return R


def _ppf_keys(F: np.ndarray, step: float, astep: float, nd: int, na: int) -> np.ndarray:
    """(...) int64 hash keys of the features F (..., 4), quantised by step (m) and astep (rad)."""
    qd = np.minimum(np.floor(F[..., 0] / step), nd - 1).astype(np.int64)
    qa = np.minimum(np.floor(F[..., 1:] / astep), na - 1).astype(np.int64)
    return ((qd * na + qa[..., 0]) * na + qa[..., 1]) * na + qa[..., 2]


def _pair_keys(q, p: np.ndarray, n: np.ndarray, refs: np.ndarray, Rr: np.ndarray, partner: np.ndarray | None = None):
    """Every pair (reference refs[i], point j != it) of the cloud p, n (S, 3) within q.diameter (j
    among ``partner`` (S,) bool where given), quantised as ``q`` (a PPFModel) does, ~2M pairs a
    chunk: yields (i, j, key, alpha bin), int64 arrays sorted by i. The features come from
    (references x points) dot products (n_r . d = n_r . p_j - n_r . p_r, ...), cheaper than
    gathering both points of every pair; Rr (R, 3, 3) the references' rotations to +x."""
    S = len(p)
    sq, ns = _dot(p, p), _dot(n, p)
    chunk = max(1, (1 << 21) // S)
    for c0 in range(0, len(refs), chunk):
        rc = refs[c0 : c0 + chunk]
        pr, nr, rr = p[rc], n[rc], Rr[c0 : c0 + chunk]
        d2 = sq[rc][:, None] + sq[None] - 2.0 * (pr @ p.T)
        d2[np.arange(len(rc)), rc] = np.inf
        if partner is not None:
            d2[:, ~partner] = np.inf
        flat = np.flatnonzero(d2 <= q.diameter**2)
        ii, jj = np.divmod(flat, S)
        dist = np.sqrt(np.maximum(d2.ravel()[flat], 0.0))
        inv = 1.0 / np.maximum(dist, 1e-12)
        F = np.empty((len(flat), 4))
        F[:, 0] = dist
        F[:, 1] = ((nr @ p.T).ravel()[flat] - _dot(nr, pr)[ii]) * inv
        F[:, 2] = (ns[jj] - (pr @ n.T).ravel()[flat]) * inv
        F[:, 3] = (nr @ n.T).ravel()[flat]
        np.arccos(np.clip(F[:, 1:], -1.0, 1.0), out=F[:, 1:])
        key = _ppf_keys(F, q.step, q.astep, q.nd, q.na)
        y = (rr[:, 1] @ p.T).ravel()[flat] - _dot(rr[:, 1], pr)[ii]
        z = (rr[:, 2] @ p.T).ravel()[flat] - _dot(rr[:, 2], pr)[ii]
        qa = np.minimum((np.mod(np.arctan2(z, y), 2.0 * np.pi) / q.astep).astype(np.int64), q.nA - 1)
        yield ii + c0, jj, key, qa


class PPFModel:
    """The model side of :func:`ppf` (built by :func:`ppf_model`): every ordered pair (i != j) of
    the model points within the diameter hashed by its quantised feature to (i, alpha_ij).

    alpha_ij is the angle about +x of R_i (m_j - m_i), R_i the rotation taking n_i to +x (T_m
    moves m_i to the origin, n_i to +x). Attributes: ``points``, ``normals`` (M, 3) (model frame,
    m); ``R`` (M, 3, 3); ``diameter``, ``step`` (m); ``astep`` (rad; 2 pi / angle_bins) and ``nA``
    (alpha bins over 2 pi); ``na`` (bins of a feature angle over [0, pi]); ``nd`` (distance bins);
    ``pairs`` (how many). The table: ``lut_start``, ``lut_count`` (nd na^3,) int32 index ``code``
    (pairs sorted by key) for the sparse keys; for the ``H`` keys of most pairs (on a flat face
    most pairs are coplanar, one key), ``Yhat`` (nA // 2 + 1, H, M) complex64: the Fourier
    transform along alpha of their (H, M, nA) counts per reference and alpha bin, with which a
    scene pair of such a key votes for all its entries at once (see :func:`_ppf_vote`)."""

    def __init__(self, pts: np.ndarray, nrm: np.ndarray, diameter: float, step: float, angle_bins: int, heavy: float = 1.0):
        self.points, self.normals = pts, nrm
        self.diameter, self.step = float(diameter), float(step)
        self.astep = 2.0 * np.pi / angle_bins
        self.nA = int(angle_bins)
        self.na = angle_bins // 2 + 1
        self.nd = int(np.ceil(self.diameter / self.step)) + 2
        self.R = _to_x(nrm)
        M = len(pts)
        keys, refs, qms = [], [], []
        for i, _, key, q in _pair_keys(self, pts, nrm, np.arange(M), self.R):
            keys.append(key)
            refs.append(i)
            qms.append(q)
        key = np.concatenate(keys)
        order = np.argsort(key, kind="stable")
        key, ref, qm = key[order], np.concatenate(refs)[order], np.concatenate(qms)[order]
        self.pairs = len(key)
        # a vote for (reference, alpha bin qs - qm) is counted at qs + nA - qm of 2 nA bins, folded
        self.code = (ref * (2 * self.nA) + self.nA - qm).astype(np.int32)
        ukey, start, count = np.unique(key, return_index=True, return_counts=True)
        size = self.nd * self.na**3
        self.lut_start = np.zeros(size, np.int32)
        self.lut_count = np.zeros(size, np.int32)
        self.lut_start[ukey] = start
        self.lut_count[ukey] = count
        # dense keys: those of at least heavy * sqrt(pairs) entries (up to 256): a scene pair
        # costs as many sparse votes as its key has entries, a dense key ~ M nA log nA per
        # reference whatever its count
        hk = np.argsort(-count, kind="stable")[:256]
        hk = hk[count[hk] >= max(16.0, heavy * np.sqrt(len(key)))] if heavy > 0 else hk[:0]
        self.H = len(hk)
        self.heavy_id = np.full(size, -1, np.int32)
        self.Yhat = None
        if self.H:
            self.heavy_id[ukey[hk]] = np.arange(self.H)
            e = np.concatenate([np.arange(start[k], start[k] + count[k]) for k in hk])
            h = np.repeat(np.arange(self.H), count[hk])
            Y = np.bincount((h * M + ref[e]) * self.nA + qm[e], minlength=self.H * M * self.nA)
            Y = np.fft.rfft(Y.reshape(self.H, M, self.nA).astype(np.float64), axis=2)
            self.Yhat = np.ascontiguousarray(np.conj(Y).transpose(2, 0, 1)).astype(np.complex64)
            self.lut_count[ukey[hk]] = 0


def _alpha(R: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(P,) the angle (rad, [0, 2 pi)) about +x of R d (R (P, 3, 3), d (P, 3)): atan2(z, y)."""
    return np.mod(np.arctan2(_dot(R[:, 2], d), _dot(R[:, 1], d)), 2.0 * np.pi)


def _alpha_bins(R: np.ndarray, d: np.ndarray, astep: float, nA: int) -> np.ndarray:
    """(P,) int64 bins of :func:`_alpha`."""
    return np.minimum((_alpha(R, d) / astep).astype(np.int64), nA - 1)


def ppf_model(
    model,
    voxel: float | None = None,
    angle_bins: int = 30,
    *,
    samples: int = 20000,
    normal_k: int = 16,
    seed: int = 0,
    heavy: float = 1.0,
) -> PPFModel:
    """The model side of :func:`ppf`, cached in a module-level dict per (model.content_hash, or a
    hash of the mesh's vertices and faces; voxel, angle_bins, samples, normal_k, seed, heavy):
    ``samples`` surface points of ``model.mesh`` (trimesh's even sampler, seeded), downsampled on a
    ``voxel`` grid (m; default PPF_VOXEL = 0.04 model.diameter), with PCA normals of ``normal_k`` neighbours
    turned to the side of the sampled faces' normals, as :func:`model_features`; all their ordered
    pairs hashed (:class:`PPFModel`). Building takes 0.2-3.5 s (M = 270-2000 points)."""
    diam = _diameter_of(model)
    voxel = PPF_VOXEL * diam if voxel is None else float(voxel)
    if not voxel > 0:
        raise InputError("voxel", f"must be positive, got {voxel}")
    if angle_bins < 4:
        raise InputError("angle_bins", f"must be at least 4, got {angle_bins}")
    key = (_mesh_key(model), round(voxel, 9), int(angle_bins), int(samples), int(normal_k), int(seed), float(heavy))
    if key not in _PPF_CACHE:
        pts, nrm = _surface(model.mesh, int(samples), int(seed))
        pts, nrm = voxel_down(pts, voxel, nrm)
        if len(pts) < 3:
            raise InputError("voxel", f"{voxel:.4g} m leaves {len(pts)} model points; need at least 3")
        pca = estimate_normals(pts, normal_k)
        nrm = pca * np.where(np.sum(pca * nrm, 1) < 0, -1.0, 1.0)[:, None]
        _PPF_CACHE[key] = PPFModel(pts, nrm, diam, voxel, int(angle_bins), float(heavy))
    return _PPF_CACHE[key]


def _ppf_vote(mdl: PPFModel, scene_points, ref_step: int, rng, normal_k: int, partner_step: int = 1):
    """Drost's voting. The scene is downsampled on the model's grid, its PCA normals turned to the
    camera (the origin); every ``ref_step``-th point (or as many drawn by ``rng``) is a
    reference r, paired with every ``partner_step``-th scene point j within the diameter; each
    pair looks up the model pairs of its key and votes (model reference i, alpha bin (qs - qm) mod
    nA) in r's accumulator, qs the alpha bin of (r, j), qm that of the model pair.

    Returns the downsampled scene (S, 3), its normals (S, 3), the references (R,) (indices into
    it), their rotations to +x (R, 3, 3), and per reference its peak: model reference (R,), alpha
    (R,) (rad, the bin's) and votes (R,) int64."""
    sp = _cloud(scene_points, "scene_points", min_points=3)
    s = voxel_down(sp, mdl.step)
    if len(s) < 3:
        raise InputError("scene_points", f"only {len(s)} voxels of {mdl.step:.4g} m are occupied; need at least 3")
    sn = estimate_normals(s, k=normal_k, viewpoint=(0.0, 0.0, 0.0))
    S, step = len(s), max(1, int(ref_step))
    refs = np.arange(0, S, step) if rng is None else np.sort(rng.choice(S, -(-S // step), replace=False))
    R, nA, M = len(refs), mdl.nA, len(mdl.points)
    Rs = _to_x(sn[refs])
    partner = np.arange(S) % max(1, int(partner_step)) == 0
    parts = []
    for ii, _, key, qs in _pair_keys(mdl, s, sn, refs, Rs, partner):
        keep = (mdl.lut_count[key] > 0) | (mdl.heavy_id[key] >= 0)
        parts.append((ii[keep], key[keep], qs[keep]))
    i, key, qs = (np.concatenate([p[k] for p in parts]) for k in range(3))  # sorted by i
    hid = mdl.heavy_id[key]
    hv = hid >= 0
    hi, hh, hq = i[hv], hid[hv].astype(np.int64), qs[hv]
    i, key, qs = i[~hv], key[~hv], qs[~hv]
    cnt = mdl.lut_count[key].astype(np.int64)
    start = mdl.lut_start[key].astype(np.int64)
    # batches of references: ~4M sparse votes, at most _VOTE_CELLS accumulator cells
    cells = M * 2 * nA
    bmax = max(1, _VOTE_CELLS // cells)
    cum = np.concatenate([[0], np.cumsum(np.bincount(i, cnt, R))])
    bounds = [0]
    while bounds[-1] < R:
        b0 = bounds[-1]
        b1 = int(np.searchsorted(cum, cum[b0] + (1 << 22), side="right")) - 1
        bounds.append(min(R, b0 + bmax, max(b0 + 1, b1)))
    lo, hlo = np.searchsorted(i, bounds), np.searchsorted(hi, bounds)
    mref = np.zeros(R, np.int64)
    abin = np.zeros(R, np.int64)
    votes = np.zeros(R, np.int64)
    base = i * cells + qs
    H = mdl.H
    for b in range(len(bounds) - 1):
        r0, r1, p0, p1, h0, h1 = bounds[b], bounds[b + 1], lo[b], lo[b + 1], hlo[b], hlo[b + 1]
        B = r1 - r0
        c = cnt[p0:p1]
        tot = int(c.sum())
        entry = np.repeat((start[p0:p1] - (np.cumsum(c) - c)).astype(np.int32), c)
        entry += np.arange(tot, dtype=np.int32)
        flat = mdl.code[entry]
        flat += np.repeat((base[p0:p1] - r0 * cells).astype(np.int32), c)
        acc2 = np.bincount(flat.astype(np.int64), minlength=B * cells).reshape(B, M, 2, nA)
        if H and h1 > h0:
            # dense keys: per reference and key the counts X over qs; their votes at alpha a are
            # sum_q X[q] Y[q - a], a circular correlation: irfft(rfft(X) conj(rfft(Y)))
            X = np.bincount(((hi[h0:h1] - r0) * H + hh[h0:h1]) * nA + hq[h0:h1], minlength=B * H * nA)
            Xh = np.fft.rfft(X.reshape(B, H, nA).astype(np.float32), axis=2).transpose(2, 0, 1)
            acc = np.fft.irfft(np.ascontiguousarray(np.matmul(Xh, mdl.Yhat).transpose(1, 2, 0)), n=nA, axis=2)
            acc += acc2[:, :, 0]
            acc += acc2[:, :, 1]
        else:
            acc = np.add(acc2[:, :, 0], acc2[:, :, 1])
        acc = acc.reshape(B, M * nA)
        win = acc.argmax(1)
        votes[r0:r1] = np.rint(acc[np.arange(B), win])
        mref[r0:r1], abin[r0:r1] = np.divmod(win, nA)
    return s, sn, refs, Rs, mref, abin * mdl.astep, votes


def _ppf_pose(mdl: PPFModel, sp: np.ndarray, Rs: np.ndarray, mref: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """(R, 4, 4) camera-from-model T = T_s^-1 R_x(alpha) T_m of each reference's peak: T_m moves
    model point mref to the origin and its normal to +x, T_s the scene reference ``sp``."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    Rx = np.zeros((len(alpha), 3, 3))
    Rx[:, 0, 0] = 1.0
    Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = ca, -sa, sa, ca
    rot = np.transpose(Rs, (0, 2, 1)) @ Rx @ mdl.R[mref]
    T = np.zeros((len(alpha), 4, 4))
    T[:, :3, :3] = rot
    T[:, :3, 3] = sp - np.einsum("nij,nj->ni", rot, mdl.points[mref])
    T[:, 3, 3] = 1.0
    return T


def _ppf_ranked(model, scene_points, voxel, ref_step, angle_bins, rng, normal_k, partner_step, cluster, average=False):
    """Every reference's peak pose, model point, scene point, votes and score, best score first
    (references without votes left out)."""
    if int(ref_step) < 1:
        raise InputError("ref_step", f"must be at least 1, got {ref_step}")
    if int(partner_step) < 1:
        raise InputError("partner_step", f"must be at least 1, got {partner_step}")
    mdl = ppf_model(model, voxel, angle_bins, normal_k=normal_k)
    s, _, refs, Rs, mref, alpha, votes = _ppf_vote(mdl, scene_points, ref_step, rng, normal_k, partner_step)
    ok = votes > 0
    if ok.sum() < 1:
        raise InputError("scene_points", "no scene pair matches a model pair (is the object in the scene?)")
    refs, Rs, mref, alpha, votes = refs[ok], Rs[ok], mref[ok], alpha[ok], votes[ok]
    T = _ppf_pose(mdl, s[refs], Rs, mref, alpha)
    score = votes.astype(np.float64)
    if cluster is not None:
        # Drost's pose clustering, soft: a reference scores the votes of all references (itself
        # included) whose poses put the model's centre within cluster[0] diameters of where its
        # pose does and differ from it by at most cluster[1] degrees
        dist, deg = float(cluster[0]), float(cluster[1])
        c = mdl.points.mean(0)
        cen = T[:, :3, :3] @ c + T[:, :3, 3]
        near = _dot(cen[:, None] - cen[None], cen[:, None] - cen[None]) < (dist * mdl.diameter) ** 2
        if deg < 180.0:
            tr = np.einsum("aij,bij->ab", T[:, :3, :3], T[:, :3, :3])
            near &= tr > 1.0 + 2.0 * np.cos(np.radians(deg))
        w = near * votes[None, :].astype(np.float64)
        score = w.sum(1)
        if average:
            # each pose replaced by its cluster's vote-weighted mean (rotation: the nearest one
            # to the weighted sum of the members' rotations), as Drost averages a cluster's poses
            u, _, vt = np.linalg.svd((w @ T[:, :3, :3].reshape(len(T), 9)).reshape(-1, 3, 3))
            d = np.sign(np.linalg.det(u @ vt))
            u[:, :, 2] *= d[:, None]
            T = T.copy()
            T[:, :3, :3] = u @ vt
            T[:, :3, 3] = (w @ cen) / score[:, None] - np.einsum("nij,j->ni", T[:, :3, :3], c)
    o = np.argsort(-score, kind="stable")
    return T[o], mdl.points[mref[o]], s[refs[o]], votes[o], score[o]


def ppf_poses(
    model,
    scene_points,
    *,
    voxel: float | None = None,
    ref_step: int = 5,
    angle_bins: int = 30,
    rng: np.random.Generator | None = None,
    normal_k: int = 16,
    partner_step: int = 4,
    cluster: tuple[float, float] | None = (0.05, 20.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Candidate poses by Drost's PPF voting: one per scene reference, its accumulator's peak
    (model reference m, alpha), T = T_s^-1 R_x(alpha) T_m.

    Args: as :func:`ppf`. Returns: poses (R, 4, 4) float64 camera-from-model and votes (R,)
    float64, best first, R <= the number of references (those without votes left out). With
    ``cluster`` (default) a pose's votes are those of all the references whose poses agree with
    it (model centres within cluster[0] diameters, rotations within cluster[1] degrees: Drost's
    pose clustering) and the pose is their vote-weighted mean (rotations: the nearest rotation
    to the weighted sum); with cluster=None each reference's own peak pose and votes."""
    T, _, _, _, score = _ppf_ranked(model, scene_points, voxel, ref_step, angle_bins, rng, normal_k, partner_step, cluster, True)
    return T, score


def ppf(
    model,
    scene_points,
    *,
    voxel: float | None = None,
    ref_step: int = 5,
    angle_bins: int = 30,
    max_matches: int = 100,
    rng: np.random.Generator | None = None,
    normal_k: int = 16,
    partner_step: int = 4,
    cluster: tuple[float, float] | None = (0.05, 20.0),
) -> Correspondences:
    """Model-to-scene matches by Point Pair Features (Drost et al. 2010), no training needed.

    The model side (:func:`ppf_model`: its surface points on a ``voxel`` grid, default 0.04
    model.diameter, and the hash table of their pairs' features quantised by the voxel and 2 pi /
    ``angle_bins``) is built once per model and cached. The scene (``scene_points`` (N, 3) float64,
    camera frame, m; the whole frame, clutter allowed) is downsampled on the same grid, its
    normals estimated from ``normal_k`` neighbours and turned to the camera; every ``ref_step``-th
    point (strided, or drawn by ``rng``) is a reference, paired with every ``partner_step``-th
    scene point within the diameter, and votes (model reference, alpha) as :func:`_ppf_vote`.
    Each reference gives one match, (the model point of its peak's model reference, the
    reference), ranked by the votes :func:`ppf_poses` gives its pose (``cluster``; None: its own
    peak's votes); the ``max_matches`` best. The ranking matters: whole frames give a reference
    per 5 voxels of every object and of the clutter, and on the stacked scenes (module docstring)
    the 100 best matches were right 4 times as often as all <= 400.

    Returns: Correspondences(model.name, (K, 3) model points, (K, 3) scene points, None, "ppf"),
    3 <= K <= max_matches, best first. Raises: InputError("scene_points", ...) for malformed or
    non-finite points, fewer than 3 occupied voxels, or fewer than 3 references with votes."""
    return ppf_with_poses(
        model, scene_points, voxel=voxel, ref_step=ref_step, angle_bins=angle_bins, max_matches=max_matches, rng=rng,
        normal_k=normal_k, partner_step=partner_step, cluster=cluster,
    )[0]  # fmt: skip


def ppf_with_poses(
    model,
    scene_points,
    *,
    voxel: float | None = None,
    ref_step: int = 5,
    angle_bins: int = 30,
    max_matches: int = 100,
    rng: np.random.Generator | None = None,
    normal_k: int = 16,
    partner_step: int = 4,
    cluster: tuple[float, float] | None = (0.05, 20.0),
):
    """:func:`ppf`'s matches and :func:`ppf_poses`' poses of one voting pass (the same keywords).

    Returns (Correspondences, (R, 4, 4) float64 poses, (R,) float64 scores), best first; the
    matches are the first ``max_matches`` references', the poses their clusters' means."""
    if max_matches < 3:
        raise InputError("max_matches", f"must be at least 3, got {max_matches}")
    T, mp, sp, _, score = _ppf_ranked(model, scene_points, voxel, ref_step, angle_bins, rng, normal_k, partner_step, cluster, True)
    if len(mp) < 3:
        raise InputError("scene_points", f"only {len(mp)} scene references got votes; need at least 3")
    k = int(max_matches)
    return Correspondences(model.name, mp[:k].astype(np.float64), sp[:k].astype(np.float64), None, "ppf"), T, score
