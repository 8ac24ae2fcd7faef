"""The wire form of the scorer's calls (POST /v1/scorer/{session}/{method}), shared by the
service and :class:`perch_jax_client.RemoteScorer`.

JSON with tagged values: ``{"$a": {dtype, shape, data}}`` a numpy array (base64 of its
little-endian bytes), ``{"$t": [...]}`` a tuple, ``{"$f": "inf" | "-inf" | "nan"}`` a
non-finite float, and perch_jax's plain types: ``$p`` Placement, ``$c`` Camera, ``$o``
Observation, ``$q`` ScoreRequest, ``$r`` ScoreResult, ``$s`` a scene's summary (camera,
scoring depth, n_observed, delta, exact). Everything else is plain JSON.
"""

from __future__ import annotations

import base64
import dataclasses
import functools
import math

import numpy as np

DTYPES = {"float32": "<f4", "float64": "<f8", "int32": "<i4", "int64": "<i8", "uint16": "<u2", "uint8": "u1", "bool": "?"}
_NAMES = {np.dtype(v).str: k for k, v in DTYPES.items()}
# the Scorer methods a search uses, callable remotely (nothing else is): the server's whitelist
# and the RemoteScorer's forwarded methods
SCORER_METHODS = (
    "add_scene", "scene", "drop_scene", "scoring_depth", "add_candidates", "subset_candidates", "drop_candidates",
    "candidate_boxes", "candidate_render", "score_candidates", "score", "refine_poses", "refine_local_poses", "evaluate",
    "compose", "footprint",
)  # fmt: skip


@dataclasses.dataclass
class SceneView:
    """What a search reads of a scorer scene (the remote stand-in for scorer._Scene)."""

    handle: str
    camera: object
    depth: np.ndarray
    n_observed: int
    delta: float
    exact: bool


def array_payload(a: np.ndarray) -> dict:
    """{dtype, shape, data: base64 of the little-endian bytes} of an array of a DTYPES type."""
    a = np.ascontiguousarray(a)
    name = _NAMES.get(a.dtype.newbyteorder("<").str if a.dtype.byteorder == ">" else a.dtype.str)
    if name is None:
        raise TypeError(f"no wire form for arrays of {a.dtype}")
    return {"dtype": name, "shape": list(a.shape), "data": base64.b64encode(a.astype(DTYPES[name]).tobytes()).decode()}


def _arr(a: np.ndarray) -> dict:
    return {"$a": array_payload(a)}


@functools.cache
def _types():
    """perch_jax's types the wire carries (imported on first use: the SDK works without perch_jax
    until a RemoteScorer call needs them)."""
    from perch_jax.geometry.camera import Camera
    from perch_jax.scene.observation import Observation
    from perch_jax.scoring.requests import Placement, ScoreRequest, ScoreResult

    return Camera, Observation, Placement, ScoreRequest, ScoreResult


def encode(x):
    """A JSON-able value of ``x`` (see the module docstring)."""
    Camera, Observation, Placement, ScoreRequest, ScoreResult = _types()
    if isinstance(x, np.ndarray):
        return _arr(x)
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else {"$f": repr(v)}
    if isinstance(x, str) or x is None:
        return x
    if isinstance(x, Placement):
        return {"$p": [x.model_id, list(x.pose)]}
    if isinstance(x, Camera):
        return {"$c": dataclasses.asdict(x)}
    if isinstance(x, Observation):
        return {"$o": {"depth": _arr(x.depth), "camera": encode(x.camera), "mask": None if x.mask is None else _arr(x.mask)}}
    if isinstance(x, ScoreRequest):
        return {"$q": {f.name: encode(getattr(x, f.name)) for f in dataclasses.fields(x)}}
    if isinstance(x, ScoreResult):
        return {"$r": {f.name: encode(getattr(x, f.name)) for f in dataclasses.fields(x)}}
    if isinstance(x, SceneView) or type(x).__name__ == "_Scene":
        return {"$s": {k: encode(getattr(x, k)) for k in ("handle", "camera", "depth", "n_observed", "delta", "exact")}}
    if isinstance(x, tuple):
        return {"$t": [encode(v) for v in x]}
    if isinstance(x, list):
        return [encode(v) for v in x]
    if isinstance(x, dict):
        return {str(k): encode(v) for k, v in x.items()}
    if hasattr(x, "__array__"):  # a device array
        return _arr(np.asarray(x))
    raise TypeError(f"no wire form for {type(x).__name__}")


def decode(x, max_elements: int = 1 << 26):
    """The value ``encode`` gave the wire form of; ValueError on a malformed one."""
    if isinstance(x, list):
        return [decode(v, max_elements) for v in x]
    if not isinstance(x, dict):
        return x
    if len(x) == 1:
        ((tag, v),) = x.items()
        if tag == "$a":
            dt = DTYPES.get(v.get("dtype")) if isinstance(v, dict) else None
            if dt is None:
                raise ValueError(f"unknown array dtype {v.get('dtype') if isinstance(v, dict) else v!r}")
            shape = tuple(int(s) for s in v["shape"])
            n = int(np.prod(shape, dtype=np.int64)) if shape else 1
            if n > max_elements or min(shape, default=0) < 0:
                raise ValueError(f"array of shape {list(shape)} over the limit of {max_elements} elements")
            raw = base64.b64decode(v["data"], validate=True)
            if len(raw) != n * np.dtype(dt).itemsize:
                raise ValueError(f"array data of {len(raw)} bytes does not fit shape {list(shape)}")
            return np.frombuffer(raw, dt).reshape(shape).copy()
        if tag == "$t":
            return tuple(decode(e, max_elements) for e in v)
        if tag == "$f":
            return float(v)
        if tag == "$p":
            from perch_jax.scoring.requests import Placement

            return Placement.of(v[0], v[1])
        if tag == "$c":
            from perch_jax.geometry.camera import Camera

            return Camera(**v)
        if tag == "$o":
            from perch_jax.scene.observation import make_observation

            return make_observation(decode(v["depth"], max_elements), decode(v["camera"]), decode(v["mask"], max_elements))
        if tag == "$q":
            from perch_jax.scoring.requests import ScoreRequest

            return ScoreRequest(**{k: decode(e, max_elements) for k, e in v.items()})
        if tag == "$r":
            from perch_jax.scoring.requests import ScoreResult

            return ScoreResult(**{k: decode(e, max_elements) for k, e in v.items()})
        if tag == "$s":
            return SceneView(**{k: decode(e, max_elements) for k, e in v.items()})
    return {k: decode(e, max_elements) for k, e in x.items()}
