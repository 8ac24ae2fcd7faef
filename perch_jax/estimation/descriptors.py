"""Model-to-scene correspondences from local shape descriptors, without training (thesis ch. 6).

The thesis's RANSAC candidates need 3D-3D matches; where no learned detector gives them, "a local
feature descriptor (e.g., FPFH)" does. This module is that source, in NumPy/SciPy only:

- :func:`voxel_down`: one point (the mean) per occupied voxel, normals averaged;
- :func:`estimate_normals`: PCA normals of the k nearest neighbours, oriented to a viewpoint;
- :func:`fpfh`: Fast Point Feature Histograms (Rusu et al., ICRA 2009) as Open3D's
  ``compute_fpfh_feature`` with ``KDTreeSearchParamHybrid(radius, max_nn)`` defines them;
- :func:`geometric`: the whole source: FPFH of the model's surface samples and of the scene,
  each scene point matched to its nearest model descriptor, the best ``max_matches`` kept, as
  :class:`~perch_jax.estimation.correspondences.Correspondences` with ``source="fpfh"``;
- :func:`ppf` and :func:`ppf_poses`: Point Pair Features (Drost, Ulrich, Navab, Ilic, CVPR 2010,
  "Model globally, match locally"): the model's pairs hashed once (:func:`ppf_model`, cached), the
  scene's references voting for (model point, rotation about their normal); each reference's
  peak gives one match (``source="ppf"``) and one 6-DoF candidate pose.

PPF lives in :mod:`perch_jax.estimation.ppf` (built on this module's helpers).

FPFH as Open3D computes it (pipelines/registration/Feature.cpp), for a point p with neighbours
N(p) = the up to ``max_nn`` nearest points at distance < ``radius``, the first of which (p itself)
is skipped:

- pair features of (p, n_p) and (q, n_q): with d = q - p, the point whose normal makes the
  smaller angle with the line is the source (if |n_p.d| < |n_q.d| the pair is swapped and d
  negated); u = n_src, v = d x u / |d x u|, w = u x v; f0 = atan2(w.n_tgt, u.n_tgt) in
  [-pi, pi], f1 = v.n_tgt, f2 = u.d/|d| (both in [-1, 1]); a zero d or a zero d x u gives
  (0, 0, 0);
- SPFH(p): 11 equal bins over each feature's range, each pair adding 100 / (|N(p)| - 1) to one
  bin per feature, so each 11-bin block sums to 100;
- FPFH(p) = SPFH(p) + per block, 100 * (sum_q w_q SPFH_block(q)) / (sum of that block), with
  w_q = 1 / |q - p|^2 (Open3D divides by the *squared* distance, not the distance of Rusu's
  paper), neighbours at distance 0 left out; a point without neighbours has the zero vector.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from perch_jax.errors import InputError
from perch_jax.estimation.correspondences import Correspondences

log = logging.getLogger("perch_jax.estimation.descriptors")

__all__ = ["estimate_normals", "fpfh", "geometric", "model_features", "voxel_down"]

BINS = 11
DIM = 3 * BINS


def _cloud(a, field: str, min_points: int = 0) -> np.ndarray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(field, f"expected (N, 3) points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(field, "contain NaN or infinity")
    if len(p) < min_points:
        raise InputError(field, f"need at least {min_points} points, got {len(p)}")
    return p


def voxel_down(points, voxel: float, normals=None):
    """One point per occupied voxel of side ``voxel`` (m; cells aligned to multiples of it).

    Args: points (N, 3) float64; normals (N, 3) or None.
    Returns: (M, 3) float64 the mean of each voxel's points, M <= N, in order of voxel index;
    with normals, also (M, 3) float64 their mean, renormalised to unit length (a voxel whose
    normals cancel keeps one of its own)."""
    p = _cloud(points, "points")
    if not voxel > 0:
        raise InputError("voxel", f"must be positive, got {voxel}")
    n = None if normals is None else _cloud(normals, "normals")
    if n is not None and len(n) != len(p):
        raise InputError("normals", f"{len(n)} normals for {len(p)} points")
    if len(p) == 0:
        return (p, np.zeros((0, 3))) if n is not None else p
    key = np.floor(p / voxel).astype(np.int64)
    key -= key.min(0)
    dims = key.max(0) + 1
    if float(np.prod(dims.astype(np.float64))) < 2.0**62:
        _, inv = np.unique(np.ravel_multi_index(key.T, dims), return_inverse=True)
    else:  # a cloud too wide for one int64 key
        _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    m = int(inv.max()) + 1
    count = np.bincount(inv, minlength=m).astype(np.float64)
    out = np.stack([np.bincount(inv, p[:, c], m) for c in range(3)], 1) / count[:, None]
    if n is None:
        return out
    ns = np.stack([np.bincount(inv, n[:, c], m) for c in range(3)], 1)
    norm = np.linalg.norm(ns, axis=1)
    bad = norm < 1e-12
    if bad.any():
        first = np.full(m, -1)
        first[inv[::-1]] = np.arange(len(inv))[::-1]  # some member of each voxel
        ns[bad] = n[first[bad]]
        norm[bad] = np.linalg.norm(ns[bad], axis=1)
    return out, ns / np.maximum(norm, 1e-300)[:, None]


def estimate_normals(points, k: int = 16, viewpoint=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(N, 3) float64 unit normals: the eigenvector of the smallest eigenvalue of the covariance
    of each point's ``k`` nearest neighbours (itself included), flipped to face ``viewpoint``
    ((3,), m; the camera at the origin for camera-frame scene points).

    Args: points (N, 3) float64, N >= 3; k >= 3 (clipped to N)."""
    p = _cloud(points, "points", min_points=3)
    if k < 3:
        raise InputError("k", f"must be at least 3, got {k}")
    k = min(int(k), len(p))
    _, idx = cKDTree(p).query(p, k=k)
    out = np.empty_like(p)
    for s in range(0, len(p), 20000):  # (chunk, k, 3) at a time
        nb = p[idx[s : s + 20000]]
        c = nb - nb.mean(1, keepdims=True)
        cov = np.einsum("nki,nkj->nij", c, c)
        _, vec = np.linalg.eigh(cov)  # ascending eigenvalues
        out[s : s + 20000] = vec[:, :, 0]
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    flip = np.einsum("ni,ni->n", out, vp - p) < 0
    out[flip] *= -1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _neighbours(p: np.ndarray, radius: float, max_nn: int):
    """Open3D's hybrid search: the up to max_nn nearest points with squared distance < radius^2.
    Returns (N, K) indices (N where absent), (N, K) squared distances (inf where absent)."""
    k = max(1, min(int(max_nn), len(p)))
    d, idx = cKDTree(p).query(p, k=k, distance_upper_bound=radius)
    if k == 1:
        d, idx = d[:, None], idx[:, None]
    d2 = d * d
    absent = ~(d2 < radius * radius)
    d2[absent] = np.inf
    idx = np.where(absent, len(p), idx)
    return idx, d2


def _dot(a, b):
    """Row-wise dot products summed x, y, z in that order, as Eigen sums a 3-vector's: the swap
    test below compares two nearly equal numbers on flat patches, where a different rounding
    (einsum's) changes the pair's source point and mirrors its f2 bin."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _pair_bins(p1, n1, p2, n2):
    """Open3D's ComputePairFeatures, binned: three (...) int arrays of bin indices in [0, 10]."""
    d = p2 - p1
    dist = np.sqrt(_dot(d, d))
    safe = np.where(dist == 0.0, 1.0, dist)
    a1 = np.clip(_dot(n1, d) / safe, -1.0, 1.0)
    a2 = np.clip(_dot(n2, d) / safe, -1.0, 1.0)
    swap = np.abs(a1) < np.abs(a2)
    src = np.where(swap[..., None], n2, n1)
    tgt = np.where(swap[..., None], n1, n2)
    d = np.where(swap[..., None], -d, d)
    f2 = np.where(swap, -a2, a1)
    v = np.cross(d, src)
    vn = np.sqrt(_dot(v, v))
    zero = (dist == 0.0) | (vn == 0.0)
    v = v / np.where(vn == 0.0, 1.0, vn)[..., None]
    w = np.cross(src, v)
    f1 = _dot(v, tgt)
    f0 = np.arctan2(_dot(w, tgt), _dot(src, tgt))
    f0, f1, f2 = (np.where(zero, 0.0, f) for f in (f0, f1, f2))
    b0 = np.floor(BINS * (f0 + np.pi) / (2.0 * np.pi))
    b1 = np.floor(BINS * (f1 + 1.0) * 0.5)
    b2 = np.floor(BINS * (f2 + 1.0) * 0.5)
    return tuple(np.clip(b, 0, BINS - 1).astype(np.int64) for b in (b0, b1, b2))


def fpfh(points, normals, radius: float, max_nn: int = 100) -> np.ndarray:
    """(N, 33) float32 Fast Point Feature Histograms, as Open3D's
    ``compute_fpfh_feature(cloud, KDTreeSearchParamHybrid(radius, max_nn))`` (transposed: Open3D
    returns (33, N)); see the module docstring for the definition.

    Args: points (N, 3) float64 (m); normals (N, 3) unit; radius (m) and max_nn: the neighbourhood
    (the point itself counts among the max_nn). Points with no neighbour get zeros."""
    p = _cloud(points, "points")
    nrm = _cloud(normals, "normals")
    if len(nrm) != len(p):
        raise InputError("normals", f"{len(nrm)} normals for {len(p)} points")
    if not radius > 0:
        raise InputError("radius", f"must be positive, got {radius}")
    if max_nn < 1:
        raise InputError("max_nn", f"must be at least 1, got {max_nn}")
    N = len(p)
    if N == 0:
        return np.zeros((0, DIM), np.float32)
    idx, d2 = _neighbours(p, radius, max_nn)
    count = np.isfinite(d2).sum(1)  # |N(p)|, p itself included
    idx, d2 = idx[:, 1:], d2[:, 1:]  # Open3D skips the first result, the point itself
    valid = np.isfinite(d2)
    rows = np.nonzero(valid)[0]
    cols = idx[valid]
    spfh = np.zeros(N * DIM)
    if len(rows):
        incr = 100.0 / (count[rows] - 1)
        for s in range(0, len(rows), 1 << 20):  # pair features in chunks of 1M pairs
            r, c = rows[s : s + (1 << 20)], cols[s : s + (1 << 20)]
            bins = _pair_bins(p[r], nrm[r], p[c], nrm[c])
            for h, off in zip(bins, (0, BINS, 2 * BINS)):
                spfh += np.bincount(r * DIM + off + h, incr[s : s + (1 << 20)], N * DIM)
    spfh = spfh.reshape(N, DIM)
    d2v = d2[valid]
    keep = d2v != 0.0
    W = scipy.sparse.csr_matrix((1.0 / d2v[keep], (rows[keep], cols[keep])), shape=(N, N))
    acc = np.asarray(W @ spfh).reshape(N, 3, BINS)
    block = acc.sum(2, keepdims=True)
    scale = np.where(block != 0.0, 100.0 / np.where(block != 0.0, block, 1.0), 0.0)
    out = (acc * scale).reshape(N, DIM) + spfh
    out[count <= 1] = 0.0
    return out.astype(np.float32)


def _surface(mesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    pts, fi = trimesh.sample.sample_surface_even(mesh, n, seed=seed)
    if len(pts) < n // 2:  # the even sampler rejects too many on some meshes
        pts, fi = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, np.float64), np.asarray(mesh.face_normals, np.float64)[fi]


def model_features(model, voxel: float, radius: float, *, samples: int = 4000, seed: int = 0, max_nn: int = 100, normal_k: int = 16):
    """The model side of :func:`geometric`: ``samples`` surface points of ``model.mesh``
    (trimesh's even sampler, seeded), voxel-downsampled, normals estimated as the scene's are
    (PCA of ``normal_k`` neighbours) and turned to the side of the sampled faces' normals, and
    their FPFH. The face normals themselves describe the model worse: they are sharp at edges
    where the scene's PCA normals are smoothed, and on the three YCB-V models of the tests the
    share of right matches (poses 0-2, no clutter) was about half as large with them.
    Returns (M, 3) float64 model-frame points, (M, 3) float64 unit normals, (M, 33) float32
    descriptors, the points without neighbours left out."""
    pts, nrm = _surface(model.mesh, int(samples), int(seed))
    pts, nrm = voxel_down(pts, voxel, nrm)
    pca = estimate_normals(pts, normal_k)
    nrm = pca * np.where(np.sum(pca * nrm, 1) < 0, -1.0, 1.0)[:, None]  # PCA's, the faces' side
    desc = fpfh(pts, nrm, radius, max_nn)
    ok = desc.any(1)
    return pts[ok], nrm[ok], desc[ok]


def geometric(
    model,
    scene_points,
    *,
    voxel: float | None = None,
    radius: float | None = None,
    max_matches: int = 300,
    mutual: bool = False,
    rng: np.random.Generator | None = None,
    model_samples: int = 4000,
    normal_k: int = 16,
    max_nn: int = 100,
) -> Correspondences:
    """Model-to-scene matches by FPFH, no training needed.

    The model's surface is sampled (``model_samples`` points; see :func:`model_features`) and the
    scene (``scene_points`` (N, 3) float64, camera frame, m; e.g. the cloud of an object's
    segment, clutter allowed) is taken as is; both are downsampled on a ``voxel`` grid (default
    model.diameter / 25), the scene's normals estimated from ``normal_k`` neighbours and turned to
    the camera at the origin, and both described by FPFH of ``radius`` (default 5 voxels). Every
    scene point is matched to the model point of the nearest descriptor (Euclidean, 33-D); with
    ``mutual`` only pairs that are also the model point's nearest scene descriptor are kept
    (falling back to all pairs, as Open3D does, if fewer than 3 remain). The ``max_matches``
    matches of smallest descriptor distance are returned.

    Args: model: an ObjectModel (only ``name``, ``mesh`` (metres) and ``diameter`` are used);
    rng: seeds the surface sampling (default: a fixed seed, so calls are repeatable).
    Returns: Correspondences(model.name, (K, 3) model points, (K, 3) scene points, None, "fpfh"),
    K <= max_matches.
    Raises: InputError("scene_points", ...) for malformed or non-finite points, or fewer than 3
    (before or after downsampling)."""
    sp = _cloud(scene_points, "scene_points", min_points=3)
    if max_matches < 3:
        raise InputError("max_matches", f"must be at least 3, got {max_matches}")
    voxel = float(model.diameter) / 25.0 if voxel is None else float(voxel)
    if not voxel > 0:
        raise InputError("voxel", f"must be positive, got {voxel}")
    radius = 5.0 * voxel if radius is None else float(radius)
    if not radius > 0:
        raise InputError("radius", f"must be positive, got {radius}")
    seed = 0 if rng is None else int(rng.integers(1 << 31))
    mp, _, mdesc = model_features(model, voxel, radius, samples=model_samples, seed=seed, max_nn=max_nn, normal_k=normal_k)
    s = voxel_down(sp, voxel)
    if len(s) < 3:
        raise InputError("scene_points", f"only {len(s)} voxels of {voxel:.4g} m are occupied; need at least 3")
    sn = estimate_normals(s, k=normal_k, viewpoint=(0.0, 0.0, 0.0))
    sdesc = fpfh(s, sn, radius, max_nn)
    ok = sdesc.any(1)
    if ok.sum() < 3 or len(mp) < 3:
        raise InputError("scene_points", f"fewer than 3 points have a neighbour within the FPFH radius {radius:.4g} m")
    s, sdesc = s[ok], sdesc[ok]
    dist, j = cKDTree(mdesc).query(sdesc, k=1)
    i = np.arange(len(s))
    if mutual:
        _, back = cKDTree(sdesc).query(mdesc[j], k=1)
        m = back == i
        if m.sum() >= 3:
            i, j, dist = i[m], j[m], dist[m]
        else:
            log.warning("%s: %d mutual FPFH matches; keeping all %d", model.name, int(m.sum()), len(i))
    best = np.argsort(dist, kind="stable")[: int(max_matches)]
    return Correspondences(model.name, mp[j[best]].astype(np.float64), s[i[best]].astype(np.float64), None, "fpfh")


_DIAMETERS: dict = {}


def _mesh_key(model) -> str:
    h = getattr(model, "content_hash", None)
    if isinstance(h, str) and h:
        return h
    import hashlib

    m = model.mesh
    v = np.ascontiguousarray(m.vertices, np.float64).tobytes()
    return hashlib.sha1(v + np.ascontiguousarray(m.faces, np.int64).tobytes()).hexdigest()


def _diameter_of(model) -> float:
    """model.diameter, once per mesh (ObjectModel computes it from the convex hull each time)."""
    k = _mesh_key(model)
    if k not in _DIAMETERS:
        _DIAMETERS[k] = float(model.diameter)
    return _DIAMETERS[k]
