"""Model-to-scene point correspondences, the input of RANSAC pose candidates (thesis ch. 6).

One type for every source: :class:`Correspondences` holds ``(N, 3)`` model-frame points and the
``(N, 3)`` camera-frame scene points they are matched to. Sources:

- given by a client: :func:`from_pairs` (3D-3D pairs) or :func:`from_keypoints` (model points
  matched to image keypoints, lifted to 3D by the depth image);
- drawn from the ground truth, for tests and benchmarks: :func:`drawn_from_truth`, with a chosen
  inlier ratio, so that what RANSAC achieves can be checked against the bound of Eq. 6.1
  (ransac.pac_bound).

- geometric, needing no training: :mod:`perch_jax.estimation.descriptors` (local shape
  descriptors of each model matched to the scene's object points).

:func:`from_json` reads a client's list of ``{model, model_points, scene_points | pixels}``
(the CLI's ``--correspondences`` file, the service's ``correspondences``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from perch_jax.errors import InputError
from perch_jax.geometry.camera import Camera

__all__ = ["Correspondences", "drawn_from_truth", "from_json", "from_keypoints", "from_pairs", "read_candidates"]

MAX_MATCHES = 100_000  # per model


@dataclasses.dataclass(frozen=True)
class Correspondences:
    """Matches of one model: ``model_points`` (N, 3) float64 in the model frame (m),
    ``scene_points`` (N, 3) float64 in the camera frame (m); ``inlier`` (N,) bool where known
    (drawn matches), else None; ``source`` names where they came from."""

    model: str
    model_points: np.ndarray
    scene_points: np.ndarray
    inlier: np.ndarray | None = None
    source: str = "given"

    def __len__(self) -> int:
        return len(self.model_points)

    @property
    def inlier_ratio(self) -> float | None:
        return None if self.inlier is None else float(self.inlier.mean())


def _points(a, field: str) -> np.ndarray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(field, f"expected (N, 3) points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(field, "contain NaN or infinity")
    return p


def from_pairs(model: str, model_points, scene_points, source: str = "given") -> Correspondences:
    """3D-3D matches given by a client: model-frame points and the camera-frame points they match."""
    m, s = _points(model_points, "model_points"), _points(scene_points, "scene_points")
    if len(m) != len(s):
        raise InputError("scene_points", f"{len(s)} scene points for {len(m)} model points")
    if len(m) < 3:
        raise InputError("model_points", f"RANSAC needs at least 3 matches, got {len(m)}")
    return Correspondences(model, m, s, None, source)


def from_keypoints(model: str, model_points, pixels, depth: np.ndarray, camera: Camera) -> Correspondences:
    """Model points matched to image keypoints ``pixels`` ((N, 2) column, row in the depth image's
    pixels), lifted to 3D with the depth (m) at the nearest pixel; matches on missing depth are
    dropped."""
    m = _points(model_points, "model_points")
    uv = np.asarray(pixels, dtype=np.float64)
    if uv.shape != (len(m), 2):
        raise InputError("pixels", f"expected ({len(m)}, 2) (column, row) pixels, got shape {uv.shape}")
    d = np.asarray(depth, dtype=np.float64)
    if d.shape != (camera.height, camera.width):
        raise InputError("depth", f"is {d.shape[1]}x{d.shape[0]} (WxH) but the camera is {camera.width}x{camera.height}")
    c = np.rint(uv[:, 0]).astype(int)
    r = np.rint(uv[:, 1]).astype(int)
    inside = (c >= 0) & (c < camera.width) & (r >= 0) & (r < camera.height)
    z = np.zeros(len(m))
    z[inside] = d[r[inside], c[inside]]
    ok = inside & np.isfinite(z) & (z > 0)
    x = (uv[ok, 0] - camera.cx) / camera.fx * z[ok]
    y = (uv[ok, 1] - camera.cy) / camera.fy * z[ok]
    return from_pairs(model, m[ok], np.stack([x, y, z[ok]], 1), source="keypoints")


def from_json(
    items, depth: np.ndarray | None = None, camera: Camera | None = None, field: str = "correspondences"
) -> list[Correspondences]:
    """A client's matches: a list of ``{"model": id, "model_points": [[x, y, z], ...], and
    "scene_points": [[x, y, z], ...] (camera frame, m) or "pixels": [[column, row], ...]}``
    (keypoints, lifted by ``depth`` (m) with ``camera``); one entry per model."""
    if not isinstance(items, list) or not items:
        raise InputError(field, "expected a non-empty list of {model, model_points, scene_points or pixels}")
    out, seen = [], set()
    for k, d in enumerate(items):
        f = f"{field}[{k}]"
        if not isinstance(d, dict) or "model" not in d or "model_points" not in d or (("scene_points" in d) == ("pixels" in d)):
            raise InputError(f, "expected {model, model_points, and one of scene_points and pixels}")
        model = str(d["model"])
        if model in seen:
            raise InputError(f"{f}.model", f"{model!r} is given twice: give one list of matches per model")
        seen.add(model)
        n = len(d["model_points"]) if isinstance(d["model_points"], list) else 0
        if n > MAX_MATCHES:
            raise InputError(f"{f}.model_points", f"{n} matches exceed the limit of {MAX_MATCHES} per model")
        try:
            if "pixels" in d:
                if depth is None or camera is None:
                    raise InputError(f"{f}.pixels", "keypoints need the frame's depth and camera")
                out.append(from_keypoints(model, d["model_points"], d["pixels"], depth, camera))
            else:
                out.append(from_pairs(model, d["model_points"], d["scene_points"]))
        except InputError as e:
            raise InputError(f"{f}.{e.field}" if not e.field.startswith(field) else e.field, e.message) from None
        except (TypeError, ValueError):
            raise InputError(f, "points must be lists of numbers") from None
    return out


def read_candidates(d, field: str = "candidates") -> dict:
    """{model: (N, 4, 4) camera-from-model poses} of a client's ``{model: [4x4, ...]}``."""
    if not isinstance(d, dict) or not d:
        raise InputError(field, "expected {model: [4x4 camera-from-model pose, ...]}")
    out = {}
    for model, poses in d.items():
        try:
            P = np.asarray(poses, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{field}.{model}", "expected a list of 4x4 poses") from None
        if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) == 0 or len(P) > MAX_MATCHES:
            raise InputError(f"{field}.{model}", f"expected 1 to {MAX_MATCHES} 4x4 poses, got shape {P.shape}")
        if not np.all(np.isfinite(P)):
            raise InputError(f"{field}.{model}", "poses contain NaN or infinity")
        out[str(model)] = P
    return out


def drawn_from_truth(
    model: str,
    surface_points: np.ndarray,
    pose: np.ndarray,
    n: int,
    inlier_ratio: float,
    rng: np.random.Generator,
    *,
    noise: float = 0.002,
    scene_points: np.ndarray | None = None,
) -> Correspondences:
    """``n`` matches of which round(n * inlier_ratio) are right: a model surface point and its
    true camera-frame position (``pose`` (4, 4) camera-from-model) plus Gaussian ``noise`` (m,
    per axis); the others pair a model point with a scene point drawn at random from
    ``scene_points`` ((M, 3), e.g. the observed cloud) or, without them, from the true positions
    of other model points (a wrong match on the object itself)."""
    if not 0.0 <= inlier_ratio <= 1.0:
        raise InputError("inlier_ratio", f"must be in [0, 1], got {inlier_ratio}")
    surf = _points(surface_points, "surface_points")
    idx = rng.integers(0, len(surf), n)
    mp = surf[idx]
    truth = mp @ pose[:3, :3].T + pose[:3, 3]
    k = int(round(n * inlier_ratio))
    inlier = np.zeros(n, bool)
    inlier[rng.permutation(n)[:k]] = True
    sp = truth + rng.normal(0.0, noise, truth.shape)
    pool = truth if scene_points is None else _points(scene_points, "scene_points")
    wrong = ~inlier
    sp[wrong] = pool[rng.integers(0, len(pool), int(wrong.sum()))]
    return Correspondences(model, mp, sp, inlier, "drawn")
