"""The support plane (thesis Sec. 3.6.2): find the table in a depth frame and align to it.

:func:`estimate_table` fits the support plane to a depth frame by RANSAC and least-squares
refinement, and returns the gravity-aligned table frame (camera-from-table, +z up). Nothing is
assumed of the camera's roll or elevation: :func:`find_up` first takes "up" to be the normal of
the plane that things stand on and touch (planes of any orientation are candidates), unless the
caller gives a hint. To hold on real frames it samples only valid pixels (holes are missing
data), scores plane hypotheses with a depth-dependent inlier band (depth noise grows with z^2),
accepts only planes whose normal lies within ``max_tilt`` of "up" (so walls and cupboard sides
beside the table are not tables), and keeps the connected table surface (so a floor or shelf at
another height is not merged in).
"""

from __future__ import annotations

import dataclasses
import math
import threading
import warnings
from typing import NamedTuple

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull
from skimage.measure import ransac

from perch_jax.errors import InputError
from perch_jax.scene.observation import Observation


def depth_sigma(z):
    """Axial noise (m) of a structured-light sensor at depth z (Nguyen et al. 2012, Kinect)."""
    z = np.asarray(z, float)
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


@dataclasses.dataclass(frozen=True)
class Table:
    """The support plane in the camera frame.

    Attributes:
      normal: (3,) unit normal, pointing up (to the camera's side).
      offset: d with normal . p + d = 0 on the plane (so normal . p + d is the height of p).
      camera_from_table: (4, 4) table frame: origin on the plane below the inliers' centroid, +z up,
        +x along the camera's x axis projected on the plane.
      inliers: (H, W) bool pixels of the table surface.
      footprint: (k, 2) table-frame x-y polygon (convex hull) of the table surface.
      rms: RMS distance of the inliers to the plane (m).
    """

    normal: np.ndarray
    offset: float
    camera_from_table: np.ndarray
    inliers: np.ndarray
    footprint: np.ndarray
    rms: float

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed height above the plane of (..., 3) camera-frame points."""
        return points @ self.normal + self.offset

    def to_table(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) camera-frame points -> table frame."""
        T = np.linalg.inv(self.camera_from_table)
        return points @ T[:3, :3].T + T[:3, 3]


def _sample_points(obs: Observation, sample: int, seed: int):
    """(valid (H, W), points (H, W, 3), points (H*W, 3), valid (H*W,), a sample of at most ``sample``
    valid points (S, 3), their inlier bands (S,), the rng) for plane finding."""
    valid = obs.valid
    if valid.sum() < 100:
        raise InputError("depth", "too few valid pixels to find a support plane")
    P = obs.camera.backproject(obs.depth)
    allp = P.reshape(-1, 3)
    vflat = valid.reshape(-1)
    idx = np.flatnonzero(vflat)
    rng = np.random.default_rng(seed)
    pick = idx if len(idx) <= sample else rng.choice(idx, sample, replace=False)
    pts = allp[pick]
    return valid, P, allp, vflat, pts, np.maximum(3 * depth_sigma(pts[:, 2]), 0.004), rng


def _fit(pts: np.ndarray):
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    n = vt[2]
    return n, -float(n @ c)


def _orient(n, d, up):
    """The plane's normal turned towards ``up``, or (``up`` None) towards the camera (d > 0)."""
    flip = (n @ up < 0) if up is not None else (d < 0)
    return (-n, -d) if flip else (n, d)


class PlaneModel:
    """A plane n . p + d = 0 (unit n) as ``skimage.measure.ransac`` fits it: data are (points (N, 3),
    inlier bands (N,)) and a point's residual is its distance to the plane in units of its band,
    so that the band can grow with the depth noise (``residual_threshold`` 1)."""

    def __init__(self, n=None, d: float = 0.0):
        self.n, self.d = n, d

    @classmethod
    def from_estimate(cls, pts: np.ndarray, band: np.ndarray) -> PlaneModel:
        if len(pts) == 3:
            (ax, ay, az), (bx, by, bz) = (pts[1] - pts[0]).tolist(), (pts[2] - pts[0]).tolist()
            n = np.array([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx])  # np.cross: 10x slower here
            nn = math.sqrt(n @ n)
            return cls(n / nn, -float(n @ pts[0]) / nn) if nn > 1e-9 else cls()
        return cls(*_fit(pts))

    def residuals(self, pts: np.ndarray, band: np.ndarray) -> np.ndarray:
        return np.abs(pts @ self.n + self.d) / band

    def __bool__(self) -> bool:  # skimage: a falsy model is a failed estimate (collinear sample)
        return self.n is not None


_WARNING_FILTERS = threading.Lock()


def fit_plane(pts, band, rng, iterations: int, valid=None):
    """RANSAC plane (n, d, inlier count) of (N, 3) points with (N,) inlier bands, or None:
    ``skimage.measure.ransac`` over 3-point samples, ``valid(n)`` rejecting sampled planes (by
    their normal, either sign), then a least-squares refit on the best sample's inliers (which
    ``valid`` is not asked again: the callers refine and check the plane they keep)."""
    if len(pts) < 3:
        return None
    # "no inliers" / "refit not valid" are handled below. warnings.catch_warnings swaps the
    # process's filters and is not thread-safe: two fits in concurrent searches, exiting out of
    # order, would leave every warning ignored for good. The lock keeps ours one at a time.
    with _WARNING_FILTERS, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model, inl = ransac(
            (pts, band),
            PlaneModel,
            3,
            1.0,
            max_trials=iterations,
            rng=rng,
            is_model_valid=None if valid is None else (lambda m, *_: valid(m.n)),
        )
    if model is None or inl is None or not model:
        return None
    return model.n, model.d, int(inl.sum())


def _ransac(pts, band, up, cos_tilt, iterations, rng):
    """Best plane (n, d, inlier count) of points by RANSAC, or None: up-facing (within the tilt
    of ``up``), or of any orientation when ``up`` is None (normal towards the camera)."""
    found = fit_plane(pts, band, rng, iterations, None if up is None else (lambda n: abs(n @ up) >= cos_tilt))
    if found is None:
        return None
    n, d = _orient(found[0], found[1], up)
    return n, d, found[2]


def _refine(allp, vflat, n, d, up, shape):
    """Least-squares refinement on the plane's inliers and its largest connected surface."""
    for _ in range(3):
        dist = np.abs(allp @ n + d)
        inl = vflat & (dist < np.maximum(3 * depth_sigma(allp[:, 2]), 0.003))
        if inl.sum() < 3:
            return None
        n, d = _orient(*_fit(allp[inl]), up)
    inl = inl.reshape(shape)
    lab, k = ndimage.label(ndimage.binary_closing(inl, iterations=2))
    if k > 1:
        sizes = ndimage.sum(inl, lab, range(1, k + 1))
        inl = inl & (lab == 1 + int(np.argmax(sizes)))
        n, d = _orient(*_fit(allp[inl.reshape(-1)]), up)
    return n, d, inl


def estimate_table(
    obs: Observation,
    up_hint=None,
    max_tilt_deg: float = 65.0,
    iterations: int = 400,
    sample: int = 30000,
    max_planes: int = 3,
    seed: int = 0,
) -> Table:
    """RANSAC support plane of a depth observation (see the module docstring).

    Up to ``max_planes`` up-facing planes are extracted one after the other (each removing its
    inliers), less those that are pieces of a larger one's surface (:func:`distinct_surfaces`);
    of those with at least ``LARGE_SHARE`` of the largest one's inliers (a smaller plane is an
    object's top or face), the table is the one the things standing on them rest on
    (:func:`resting_votes`) -- not simply the largest plane (a floor can be larger than a table
    top, and the top of a large box near the camera can hold as many points as a half-hidden
    table), nor the lowest (LM-O's objects stand on a board 13 mm above the table beside it).
    When nothing in view touches a plane (a camera straight above), the lowest of those with
    points standing on them (1-30 cm above, over the plane's surface).

    With no ``up_hint`` nothing is assumed of the camera's roll or elevation: "up" is first found
    as the normal of the plane things stand on (:func:`find_up`), then the table is looked for
    within ``UP_TOLERANCE_DEG`` of it as above.

    Args:
      obs: the observation (its mask, if any, limits where the table is looked for).
      up_hint: approximate "up" in the camera frame, e.g. (0, -1, 0), image-up, for a camera
        that is not rolled by more than ``max_tilt_deg``; None: find it.
      max_tilt_deg: planes whose normal is further than this from ``up_hint`` are not tables.
    """
    if up_hint is None:
        up = find_up(obs, iterations=iterations, sample=sample, seed=seed)
        return estimate_table(obs, up, UP_TOLERANCE_DEG, iterations, sample, max_planes, seed)
    valid, P, allp, vflat, pts, band, rng = _sample_points(obs, sample, seed)
    up = np.asarray(up_hint, float)
    up /= np.linalg.norm(up)
    cos_tilt = math.cos(math.radians(max_tilt_deg))
    candidates = []
    remaining = np.ones(len(pts), bool)
    walls = None
    for _ in range(max_planes):
        if remaining.sum() < 50:
            break
        found = _ransac(pts[remaining], band[remaining], up, cos_tilt, iterations, rng)
        if found is None or found[2] < max(50, 0.03 * len(pts)):
            break
        n, d, _ = found
        ref = _refine(allp, vflat, n, d, up, valid.shape)
        if ref is None:
            break
        n, d, inl = ref
        remaining &= np.abs(pts @ n + d) >= band
        if n @ np.zeros(3) + d <= 0:  # the camera must be above a table
            continue
        if n @ up < cos_tilt:  # the refit slid onto another surface (a wall it cuts): not a table
            continue
        if walls is None:  # walls beside the table stand on the floor: they are no support
            walls = wall_mask(P, valid & ~inl, n, 0.4, wall_band=0.0).reshape(-1)
        # support: points standing on it, over its surface (x-y within its inliers' bounding box),
        # higher than 1 cm, 3 sigma of the noise model and 4 x the plane's own measured residual
        # (a far floor's noise, and its pieces the table cuts off, do not stand on it; isolated
        # pixels, the flying pixels of its edges, neither)
        rms = float(np.sqrt(np.mean((allp[inl.reshape(-1)] @ n + d) ** 2)))
        stand, _ = _standing(P, valid, inl, n, d, walls, lo=np.maximum(3 * depth_sigma(allp[:, 2]), max(0.01, 4 * rms)))
        candidates.append(Candidate(n, d, inl, rms, stand))
    if not candidates:
        raise InputError("depth", f"no support plane found within {max_tilt_deg} degrees of the expected up direction")
    candidates = distinct_surfaces(candidates)
    # a table is a large surface: planes of under a quarter of the largest one's inliers are an
    # object's top or face (the stacked scenes' boxes, with objects lying on them)
    biggest = max(c.count for c in candidates)
    large = [c for c in candidates if c.count >= LARGE_SHARE * biggest]
    votes = resting_votes(P, large)
    if votes.max() > 0:
        # the table is the surface the objects rest on: the plane most object pixels touch
        best = large[int(np.argmax(votes))]
    else:
        # no contact in view (a camera straight above sees only tops): the lowest surface things
        # stand on, among the planes with at least a quarter of the best support (a box top can
        # rival a half-hidden table; a floor has nothing standing on it in view)
        top = max(c.support for c in candidates)
        best = max((c for c in candidates if c.support >= 0.25 * top), key=lambda c: c.offset)
    n, d, inl, rms = best.normal, best.offset, best.inliers, best.rms
    q = allp[inl.reshape(-1)]
    # Table frame: z = n; x = camera x projected on the plane; origin below the inliers' centroid.
    x, y = _plane_axes(n)
    c = q.mean(0)
    origin = c - (c @ n + d) * n
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, n], 1)
    T[:3, 3] = origin
    table = Table(n, d, T, inl, np.zeros((0, 2)), rms)
    xy = table.to_table(q)[:, :2]
    try:
        hull = xy[ConvexHull(xy).vertices]
    except Exception:
        hull = np.array([xy.min(0), [xy[:, 0].max(), xy[:, 1].min()], xy.max(0), [xy[:, 0].min(), xy[:, 1].max()]])
    return dataclasses.replace(table, footprint=hull)


UP_TOLERANCE_DEG = 20.0  # the table is looked for this close to the "up" that find_up found
CONTACT_HEIGHT = 0.015  # points this close above a support plane touch it (m)
WALL_AREA = 0.2  # m^2: a flat patch this large is no object's side (a YCB pitcher's is ~0.05)
SAME_SURFACE = 0.5  # a plane with this share of its inliers beside a larger plane's is a piece of it
LARGE_SHARE = 0.25  # a table has at least this share of the largest plane's inliers
MIN_BLOB = 100  # pixels: smaller connected pieces of what stands on the planes are not objects
SINK = 0.005  # m: a thing's lowest points this far below a plane (or 3 sigma of the noise) are in it


class Candidate(NamedTuple):
    """An up-facing plane found in the frame: n . p + d = 0, its (H, W) inlier mask, RMS
    residual and (H, W) mask of what stands on it."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray
    rms: float
    standing: np.ndarray

    @property
    def count(self) -> int:  # its inliers
        return int(self.inliers.sum())

    @property
    def support(self) -> int:  # what stands on it
        return int(self.standing.sum())


def distinct_surfaces(candidates: list) -> list:
    """The candidate planes less those that are pieces of a larger one's surface.

    A sensor's depth distortion and noise split one table into several planes: the first RANSAC
    plane takes the core of the surface, and what is left of it beyond the inlier band (its
    far rim, its noisy fringe) fits a second plane a few degrees and centimetres off, whose
    inliers lie among the first's (YCB-V scene 1: 82 % within 2 pixels of them). Such a plane
    is dropped: a plane of its own, like a board on the table or a box top, lies beside the
    larger plane's pixels only along its edge.
    """
    kept: list[Candidate] = []
    for c in sorted(candidates, key=lambda c: -c.count):
        beside = (c.inliers & ndimage.binary_dilation(k.inliers, iterations=2) for k in kept)
        if not any(b.sum() >= SAME_SURFACE * c.inliers.sum() for b in beside):
            kept.append(c)
    return kept


def resting_votes(P: np.ndarray, candidates: list) -> np.ndarray:
    """(len(candidates),) pixels of the things standing on the planes that rest on each plane.

    What stands on any of the planes, less the planes' own surfaces (their inliers, dilated by
    2 pixels), is cut into connected pieces (of ``MIN_BLOB`` pixels or more); each piece rests on
    the nearest plane below its lowest points (their 2nd percentile of height), of those it
    stands on (half its pixels in the plane's standing mask: over its surface), that it does not
    sink into by more than max(SINK, 3 sigma of the depth noise at the piece) (a plane tilted
    through the objects is not under them), if it reaches down to within max(CONTACT_HEIGHT,
    3 sigma) of it (the contact band left after the planes' dilated inliers: 10-13 mm on the
    real frames). A piece whose lowest visible point is higher above every plane (a camera
    straight above sees only tops) votes for none. Objects on a board on a table rest on the
    board (LM-O), things on a box top on the box, the box and what stands beside it on the
    table. ``P`` is (H, W, 3) camera-frame points.
    """
    planes = np.zeros(P.shape[:2], bool)
    things = np.zeros(P.shape[:2], bool)
    for c in candidates:
        planes |= ndimage.binary_dilation(c.inliers, iterations=2)
        things |= c.standing
    things &= ~planes
    lab, _ = ndimage.label(things)
    N = np.stack([c.normal for c in candidates])
    D = np.array([c.offset for c in candidates])
    votes = np.zeros(len(candidates))
    for b, sl in enumerate(ndimage.find_objects(lab), start=1):
        if sl is None:
            continue
        piece = lab[sl] == b
        if piece.sum() < MIN_BLOB:
            continue
        pts = P[sl][piece]
        gaps = np.percentile(pts @ N.T + D, 2, axis=0)
        sigma3 = 3 * float(depth_sigma(np.median(pts[:, 2])))
        over = np.array([c.standing[sl][piece].mean() >= 0.5 for c in candidates])  # over the plane's surface
        gaps = np.where(over & (gaps >= -max(sigma3, SINK)), gaps, np.inf)  # a plane it sinks into is not under it
        j = int(np.argmin(gaps))
        if gaps[j] <= max(CONTACT_HEIGHT, sigma3):
            votes[j] += len(pts)
    return votes


def _plane_axes(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """In-plane unit axes (x, y) of a plane with unit normal n: x is the camera's x projected on
    the plane (its y when the normal is along x), y = n x x."""
    x = np.array([1.0, 0, 0]) - n[0] * n
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0, 1.0, 0]) - n[1] * n
    x /= np.linalg.norm(x)
    return x, np.cross(n, x)


def _standing(P, valid, inl, n, d, walls, lo=None, opening: bool = True):
    """(H, W) bool points standing on the plane (n, d), and (H, W) heights above it: ``lo`` (m;
    default 3 sigma of the depth noise, >= 4 mm) to 30 cm above it, over its surface's extent
    (the x-y bounding box of its inliers), not on ``walls``; isolated pixels removed if
    ``opening``."""
    allp = P.reshape(-1, 3)
    h = allp @ n + d
    x_ax, y_ax = _plane_axes(n)
    q = allp[inl.reshape(-1)]
    u, v = q @ x_ax, q @ y_ax
    su, sv = allp @ x_ax, allp @ y_ax
    lo = np.maximum(3 * depth_sigma(allp[:, 2]), 0.004) if lo is None else lo
    stand = valid.reshape(-1) & ~walls & (h > lo) & (h < 0.3)
    stand &= (su >= u.min()) & (su <= u.max()) & (sv >= v.min()) & (sv <= v.max())
    stand = stand.reshape(valid.shape)
    return (ndimage.binary_opening(stand, structure=np.ones((2, 2))) if opening else stand), h.reshape(valid.shape)


def find_up(obs: Observation, *, max_planes: int = 5, iterations: int = 400, sample: int = 30000, seed: int = 0) -> np.ndarray:
    """The camera-frame "up": the normal of the plane that things stand on, with no assumption on
    the camera's roll or elevation.

    Up to ``max_planes`` planes of any orientation are extracted (normals towards the camera).
    Each is scored by what stands on it (points 1-30 cm above it, over its surface, walls
    perpendicular to it removed) and by what touches it: standing points within
    ``CONTACT_HEIGHT`` of it. Objects rest on a table and touch it; they stand in front of a wall
    without touching it. Among the planes with at least a quarter of the best support, the one
    with the most contact points wins; when none has contact (a camera straight above the objects
    sees only their tops), the one with the most support.
    """
    valid, P, allp, vflat, pts, band, rng = _sample_points(obs, sample, seed)
    remaining = np.ones(len(pts), bool)
    cands = []
    for _ in range(max_planes):
        if remaining.sum() < 50:
            break
        found = _ransac(pts[remaining], band[remaining], None, -1.0, iterations, rng)
        if found is None or found[2] < max(50, 0.03 * len(pts)):
            break
        ref = _refine(allp, vflat, found[0], found[1], None, valid.shape)
        if ref is None:
            break
        n, d, inl = ref
        remaining &= np.abs(pts @ n + d) >= band
        walls = wall_mask(P, valid & ~inl, n, 0.4, wall_band=0.0).reshape(-1)
        stand, h = _standing(P, valid, inl, n, d, walls)
        contact = int((stand & (h < CONTACT_HEIGHT)).sum())
        cands.append((int(stand.sum()), contact, n))
    if not cands or max(c[0] for c in cands) == 0:
        raise InputError("depth", "no support plane found: no plane in view has anything standing on it")
    top = max(c[0] for c in cands)
    supported = [c for c in cands if c[0] >= 0.25 * top]
    best = max(supported, key=lambda c: (c[1], c[0])) if max(c[1] for c in supported) > 0 else max(supported, key=lambda c: c[0])
    return best[2]


def wall_mask(
    P: np.ndarray, keep: np.ndarray, up: np.ndarray, min_extent: float, rounds: int = 5, seed: int = 0, wall_band: float = 0.025
) -> np.ndarray:
    """(H, W) bool points on large vertical planes (walls, cupboard sides) among ``keep``.

    Vertical (normal within 15 degrees of horizontal), a connected patch of it wider than
    ``min_extent`` and taller than 30 cm, or 1.5 times as wide (the image may show only its foot),
    or of ``WALL_AREA`` (width x height, each >= 15 cm): larger than any object on a table, so an
    object's side is not taken for a wall.
    """
    out = np.zeros(keep.shape, bool)
    seen = np.zeros(keep.size, bool)  # vertical planes examined (walls or objects' sides)
    idx = np.flatnonzero(keep.reshape(-1))
    if len(idx) < 500:
        return out
    allp = P.reshape(-1, 3)
    rng = np.random.default_rng(seed)
    for _ in range(rounds):
        idx = idx[~seen[idx]]
        if len(idx) < 500:
            break
        pick = idx if len(idx) <= 20000 else rng.choice(idx, 20000, replace=False)
        pts = allp[pick]
        band = np.maximum(3 * depth_sigma(pts[:, 2]), 0.006)
        found = fit_plane(pts, band, rng, 300, lambda n: abs(n @ up) <= 0.26)  # vertical: within 15 degrees
        if found is None or found[2] < 0.05 * len(pts):
            break
        n, d, _ = found
        inl = keep.reshape(-1) & (np.abs(allp @ n + d) < np.maximum(3 * depth_sigma(allp[:, 2]), 0.006))
        horiz = np.cross(up, n)
        horiz /= max(np.linalg.norm(horiz), 1e-9)
        seen |= inl
        # Measured per connected patch of inliers, the largest first: a plane that slices through
        # several objects has many small patches, a wall large ones (a table in front of it may
        # cut it in two: each piece is tested). Extents between the 2nd and 98th percentiles, so
        # that stray points do not make a patch look wide.
        lab, n_lab = ndimage.label(
            ndimage.binary_closing(inl.reshape(keep.shape), np.ones((3, 3))) & inl.reshape(keep.shape), np.ones((3, 3))
        )
        if n_lab == 0:
            continue
        sizes = np.bincount(lab.reshape(-1))[1:]
        flat = lab.reshape(-1)
        near = None
        for k in np.argsort(-sizes)[:4]:
            if sizes[k] < max(10, 0.05 * sizes.max()):
                break
            big = flat == k + 1
            width = float(np.subtract(*np.percentile(allp[big] @ horiz, [98, 2])))
            height = float(np.subtract(*np.percentile(allp[big] @ up, [98, 2])))
            # a wall: wide and tall, or very wide (the image may show only its foot), or larger in
            # area than any object's side (a table seen through a narrow lens); else an object's
            # side: set aside, look on
            if not (
                (width >= min_extent and height >= 0.3)
                or (width >= 1.5 * min_extent and height >= 0.03)
                or (width * height >= WALL_AREA and min(width, height) >= 0.15)
            ):
                continue
            if near is None:
                # a wall's far points scatter with the depth noise: take what is close to its plane
                # and connected to a wall-sized patch
                near = keep.reshape(-1) & (np.abs(allp @ n + d) < np.maximum(wall_band, 4 * depth_sigma(allp[:, 2])))
                nl = ndimage.label(near.reshape(keep.shape), np.ones((3, 3)))[0].reshape(-1)
            ids = np.unique(nl[big & near])
            part = near & np.isin(nl, ids[ids > 0])
            out |= part.reshape(keep.shape)
            seen |= part
    return out
