"""Object models: load a mesh, check it, and preprocess it for search and scoring.

``load_model`` reads OBJ/PLY/STL/GLB/GLTF/OFF with trimesh, converts units to metres (explicit,
or inferred from the size with a logged warning), rejects meshes that cannot be right (empty,
non-finite, degenerate, oversized) with an error naming the problem, and builds:

- the render mesh: optionally decimated to a target face count, with its geometric error against
  the original measured (surface samples to the other surface, both ways) and reported;
- its meshlets for the renderer, with back-face culling enabled only when a check shows that no
  back face is ever a first hit;
- the volume grid V(O) used by the observed cost;
- resting poses on a support plane (computed, merged and floored, or given);
- the declared rotational symmetry.

Preprocessing is cached on disk by a hash of the file's bytes and the preprocessing parameters
(``$PERCH_JAX_CACHE``, default ``~/.cache/perch-jax``).
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import io
import json
import logging
import os
import pathlib
import threading
import zipfile

import numpy as np
import trimesh

from perch_jax.errors import InputError
from perch_jax.geometry.jaxconfig import cache_dir
from perch_jax.geometry.render import Meshlets, build_meshlets
from perch_jax.geometry.resting import RestingPoses, given_resting_poses, stable_resting_poses
from perch_jax.geometry.symmetry import Symmetry
from perch_jax.geometry.volume import VolumeGrid, build_volume

log = logging.getLogger("perch_jax.geometry.models")

FORMATS = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
MAX_FACES = 2_000_000  # larger meshes are refused: decimate them first
MAX_EXTENT_M = 3.0  # objects larger than this (after unit conversion) are refused
MIN_EXTENT_M = 0.005
DEFAULT_RENDER_FACES = 1000
CACHE_VERSION = "5"  # 4: steady resting poses kept (resting.stable_resting_poses); 5: render.MESHLET_FLOOR
LOADED_MAX = 64  # models load_model keeps in memory (the most recently loaded)
_loaded: collections.OrderedDict = collections.OrderedDict()
_loaded_lock = threading.Lock()


def find_ycbv() -> pathlib.Path | None:
    """The YCB-V models folder: $PERCH_JAX_YCBV, or ../shared/ycbv/models from here or the repo."""
    cands = []
    if os.environ.get("PERCH_JAX_YCBV"):
        cands.append(pathlib.Path(os.environ["PERCH_JAX_YCBV"]))
    here = pathlib.Path(__file__).resolve().parents[2]  # the repository, for an editable install
    for base in (pathlib.Path.cwd(), here):
        cands.append(base.parent / "shared" / "ycbv" / "models")
    for c in cands:
        if c.is_dir() and any(c.glob("*.ply")):
            return c
    return None


@dataclasses.dataclass(frozen=True)
class RenderMesh:
    """The mesh the scorer renders, and how far it is from the original.

    Attributes:
      vertices: (V, 3) float64 metres; faces: (F, 3) int64.
      meshlets: the renderer's layout of the same triangles.
      error: geometric error against the original in millimetres: ``mean``, ``p95`` and ``max`` of
        the distance from surface samples of either mesh to the other surface, plus face counts.
    """

    vertices: np.ndarray
    faces: np.ndarray
    meshlets: Meshlets
    error: dict


@dataclasses.dataclass(frozen=True)
class ObjectModel:
    """A preprocessed object model (metres, in the frame of the file)."""

    name: str
    mesh: trimesh.Trimesh
    render: RenderMesh
    volume: VolumeGrid
    resting: RestingPoses
    symmetry: Symmetry
    units: str
    content_hash: str
    source: str = ""
    render_faces: int | None = DEFAULT_RENDER_FACES  # the decimation target it was loaded with

    @property
    def diameter(self) -> float:
        """Largest distance between two vertices (m), as in BOP's models_info.json."""
        return _diameter(self.mesh.vertices)

    @property
    def radius(self) -> float:
        """Largest distance from the model origin to a vertex (m)."""
        return float(np.linalg.norm(self.mesh.vertices, axis=1).max())

    @property
    def extents(self) -> np.ndarray:
        return np.asarray(self.mesh.extents)

    def summary(self) -> dict:
        return {
            "name": self.name,
            "faces": int(len(self.mesh.faces)),
            "render_faces": int(len(self.render.faces)),
            "render_error_mm": self.render.error,
            "culling": self.render.meshlets.closed,
            "extents_m": [round(float(x), 5) for x in self.extents],
            "units": self.units,
            "symmetry": self.symmetry.to_dict(),
            "resting_poses": len(self.resting),
            "resting_probabilities": [round(float(p), 4) for p in self.resting.probabilities],
            "hash": self.content_hash,
        }


def read_mesh(path, field: str = "model.path") -> trimesh.Trimesh:
    """Read a mesh file into one Trimesh (scenes are flattened), or raise InputError."""
    p = pathlib.Path(path)
    if not p.exists():
        raise InputError(field, f"no such file: {p}")
    if p.suffix.lower() not in FORMATS:
        raise InputError(field, f"unsupported mesh format {p.suffix!r}; use one of {', '.join(FORMATS)}")
    try:
        loaded = trimesh.load(str(p), force="mesh", process=False)
    except Exception as e:  # trimesh raises many types for corrupt files
        raise InputError(field, f"cannot read {p.name}: {e}") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise InputError(field, f"{p.name} holds no triangle mesh")
    return loaded


def mesh_from_arrays(vertices, faces) -> trimesh.Trimesh:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError("model.vertices", f"expected shape (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise InputError("model.faces", f"expected integer shape (F, 3), got {f.shape} {f.dtype}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise InputError("model.faces", "face indices out of range of the vertices")
    return trimesh.Trimesh(v, f, process=False)


def check_mesh(mesh: trimesh.Trimesh, units: str, field: str = "model") -> tuple[trimesh.Trimesh, str]:
    """Validate a mesh and convert it to metres. Returns (mesh in metres, units used)."""
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise InputError(field, "the mesh is empty (no triangles)")
    if len(mesh.faces) > MAX_FACES:
        raise InputError(field, f"{len(mesh.faces)} triangles is more than the limit of {MAX_FACES}; decimate the mesh first")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError(field, "vertex coordinates contain NaN or infinity")
    mesh = mesh.copy()
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise InputError(field, "the mesh is degenerate: every triangle has zero area")
    ext = float(mesh.extents.max())
    if units == "auto":
        if ext >= 5.0:
            units = "mm"
        elif ext <= 2.0:
            units = "m"
        else:
            raise InputError(
                f"{field}.units",
                f"cannot infer units from a size of {ext:g}: it is a 2-5 m object or a 2-5 mm one; pass units='m' or 'mm'",
            )
        log.warning("model units inferred as %r from its largest extent %.4g; pass units explicitly to silence this", units, ext)
    if units not in ("m", "mm"):
        raise InputError(f"{field}.units", f"must be 'm', 'mm' or 'auto', got {units!r}")
    if units == "mm":
        mesh.apply_scale(1e-3)
    ext_m = float(mesh.extents.max())
    if ext_m > MAX_EXTENT_M:
        raise InputError(field, f"the model is {ext_m:.3g} m across, more than {MAX_EXTENT_M} m; are the units right (units={units!r})?")
    if ext_m < MIN_EXTENT_M:
        raise InputError(
            field,
            f"the model is {ext_m * 1000:.3g} mm across, less than {MIN_EXTENT_M * 1000:g} mm; are the units right (units={units!r})?",
        )
    if np.sort(mesh.extents)[1] < 1e-6:
        raise InputError(field, "the mesh is degenerate: it is flat along two axes (a line)")
    if float(np.linalg.norm(mesh.vertices.mean(0))) > 2 * ext_m:
        log.warning("model origin is %.3g m from its vertices; poses refer to that origin", float(np.linalg.norm(mesh.vertices.mean(0))))
    if not mesh.is_watertight:
        log.info("mesh is not watertight (trimesh); back-face culling is checked on sample views")
    return mesh, units


def decimate(mesh: trimesh.Trimesh, faces: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation to about ``faces`` triangles (None or a larger target keeps the mesh)."""
    if faces is None or faces >= len(mesh.faces):
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if faces < 12:
        raise InputError("model.render_faces", f"must be at least 12, got {faces}")
    import fast_simplification

    v, f = fast_simplification.simplify(
        np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32), target_reduction=1 - faces / len(mesh.faces)
    )
    if len(f) == 0:
        raise InputError("model.render_faces", f"decimation to {faces} faces removed every triangle")
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def surface_error(a: trimesh.Trimesh, b: trimesh.Trimesh, n: int = 4000, seed: int = 0) -> dict:
    """Symmetric surface distance between two meshes in millimetres (mean, p95, max of samples)."""
    rng = np.random.default_rng(seed)
    d = []
    for src, dst in ((a, b), (b, a)):
        pts = trimesh.sample.sample_surface(src, n, seed=int(rng.integers(2**31)))[0]
        _, dist, _ = trimesh.proximity.closest_point(dst, pts)
        d.append(dist)
    d = np.concatenate(d) * 1000
    return {"mean": round(float(d.mean()), 3), "p95": round(float(np.percentile(d, 95)), 3), "max": round(float(d.max()), 3)}


CULL_TOL_M = 1e-3  # culling may move a pixel's depth by at most this (decimation folds)


def culling_check(meshlets: Meshlets, views: int = 24, seed: int = 0) -> dict:
    """Whether back-face culling leaves ``views`` random views of the mesh unchanged.

    Culling is exact for a closed, consistently oriented surface. Decimation can leave small folds
    where a back face pokes in front of a front face; culling then moves those pixels' depth by
    less than the render mesh's own error. The check accepts culling when coverage is identical
    (at most 0.01% of pixels differ) and no depth moves by more than CULL_TOL_M.

    Returns a dict: ok, pixels (hit pixels compared), coverage_diff, depth_diff_px, max_depth_diff_mm.
    """
    from perch_jax.geometry.camera import Camera
    from perch_jax.geometry.render import render_full

    rng = np.random.default_rng(seed)
    radius = float(np.linalg.norm(meshlets.corners, axis=1).max())
    cam = Camera(200.0, 200.0, 47.5, 47.5, 96, 96)
    poses = []
    for _ in range(views):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        w, x, y, z = q
        R = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
            ]
        )
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = [0, 0, 3.0 * radius + 0.02]
        poses.append(T)
    poses = np.stack(poses)
    open_ = render_full(dataclasses.replace(meshlets, closed=False), poses, cam)
    culled = render_full(dataclasses.replace(meshlets, closed=True), poses, cam)
    hit = open_ > 0
    coverage = int((hit != (culled > 0)).sum())
    both = hit & (culled > 0)
    diff = np.abs(open_ - culled)[both]
    out = {
        "pixels": int(hit.sum()),
        "coverage_diff": coverage,
        "depth_diff_px": int((diff > 1e-6).sum()),
        "max_depth_diff_mm": round(float(diff.max() * 1000) if diff.size else 0.0, 3),
    }
    out["ok"] = bool(coverage <= 1e-4 * max(out["pixels"], 1) and (diff.max() if diff.size else 0.0) <= CULL_TOL_M)
    return out


def load_model(
    path=None,
    *,
    vertices=None,
    faces=None,
    units: str = "auto",
    name: str | None = None,
    symmetry=None,
    render_faces: int | None = DEFAULT_RENDER_FACES,
    resting_poses=None,
    resting_probabilities=None,
    resting_floor: float = 0.05,
    use_cache: bool = True,
) -> ObjectModel:
    """Load and preprocess an object model.

    Args:
      path: mesh file (OBJ, PLY, STL, GLB, GLTF, OFF); or give ``vertices`` and ``faces`` arrays.
      units: "m", "mm" or "auto" (inferred from the size, with a warning).
      name: defaults to the file's stem.
      symmetry: a Symmetry, dict or string ("none", "continuous[:x,y,z]", "discrete:n[:x,y,z]").
      render_faces: decimate the render mesh to about this many faces; None keeps the mesh as is.
      resting_poses: explicit (n, 3, 3) table-from-model rotations; default: computed stable poses.
      resting_probabilities: weights of the explicit resting poses (default uniform).
      resting_floor: drop computed resting poses less likely than this.
      use_cache: reuse and store preprocessing results on disk; and in memory: a file loaded again
        with the same bytes, arguments and disk cache gives the same ObjectModel object (the
        LOADED_MAX most recent are kept; do not modify a model's arrays or mesh).
    """
    key = None
    if path is not None:
        raw = pathlib.Path(path).read_bytes() if pathlib.Path(path).exists() else b""
        content = hashlib.sha256(raw)  # the file's bytes, hashed once: the memory key and the disk digest
        if use_cache and raw and resting_poses is None and resting_probabilities is None:
            spec = Symmetry.parse(symmetry).spec()
            key = (content.hexdigest(), str(path), units, name, spec, render_faces, resting_floor, str(cache_dir()))
            with _loaded_lock:
                if key in _loaded:
                    _loaded.move_to_end(key)
                    return _loaded[key]
        mesh = read_mesh(path)
        name = name or pathlib.Path(path).stem
        source = str(path)
    elif vertices is not None and faces is not None:
        mesh = mesh_from_arrays(vertices, faces)
        content = hashlib.sha256(np.ascontiguousarray(mesh.vertices).tobytes() + np.ascontiguousarray(mesh.faces).tobytes())
        name = name or "model"
        source = "<arrays>"
    else:
        raise InputError("model", "give a mesh file path, or vertices and faces")
    symmetry = Symmetry.parse(symmetry)
    if resting_floor < 0 or resting_floor >= 1:
        raise InputError("model.resting_floor", f"must be in [0, 1), got {resting_floor}")
    if render_faces is not None and (not isinstance(render_faces, (int, np.integer)) or render_faces < 12):
        raise InputError("model.render_faces", f"must be an integer >= 12 or None, got {render_faces!r}")
    mesh, units_used = check_mesh(mesh, units)
    params = {
        "v": CACHE_VERSION,
        "units": units_used,
        "render_faces": render_faces,
        "floor": resting_floor,
        "resting": None if resting_poses is None else np.asarray(resting_poses, float).round(9).tolist(),
        "resting_p": None if resting_probabilities is None else np.asarray(resting_probabilities, float).round(9).tolist(),
    }
    h = content.copy()  # = sha256(bytes + params), as before
    h.update(json.dumps(params, sort_keys=True).encode())
    digest = h.hexdigest()[:24]
    cached = _cache_load(digest) if use_cache else None
    if cached is not None:
        render, volume, resting = cached
    else:
        rv, rf = decimate(mesh, render_faces)
        rmesh = trimesh.Trimesh(rv, rf, process=False)
        error = surface_error(mesh, rmesh) if len(rf) != len(mesh.faces) else {"mean": 0.0, "p95": 0.0, "max": 0.0}
        error.update(faces_in=int(len(mesh.faces)), faces_out=int(len(rf)))
        meshlets = build_meshlets(rv, rf, closed=False)
        cull = culling_check(meshlets)
        meshlets = dataclasses.replace(meshlets, closed=cull["ok"])
        error["culling"] = cull
        render = RenderMesh(rv, rf, meshlets, error)
        volume = build_volume(mesh)
        if resting_poses is not None:
            resting = given_resting_poses(mesh, resting_poses, resting_probabilities)
        else:
            resting = stable_resting_poses(mesh, floor=resting_floor)
        if use_cache:
            _cache_store(digest, render, volume, resting)
    if render.error.get("max", 0) > 0:
        log.info(
            "%s: render mesh %d -> %d faces, error mean %.2f mm, max %.2f mm",
            name,
            render.error["faces_in"],
            render.error["faces_out"],
            render.error["mean"],
            render.error["max"],
        )
    model = ObjectModel(name, mesh, render, volume, resting, symmetry, units_used, digest, source, render_faces)
    if key is not None:
        with _loaded_lock:
            _loaded[key] = model
            while len(_loaded) > LOADED_MAX:
                _loaded.popitem(last=False)
    return model


def forget_loaded() -> None:
    """Drop the models :func:`load_model` keeps in memory (the disk cache stays)."""
    with _loaded_lock:
        _loaded.clear()


def _diameter(v: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    v = np.asarray(v, dtype=np.float64)
    try:
        hv = v[ConvexHull(v).vertices]
    except Exception:
        hv = v
    if len(hv) > 4000:
        hv = hv[np.random.default_rng(0).choice(len(hv), 4000, replace=False)]
    d2 = ((hv[:, None, :] - hv[None, :, :]) ** 2).sum(-1)
    return float(np.sqrt(d2.max()))


# ----------------------------------------------------------------------------------------------
# Disk cache: one .npz per content hash.


def _cache_path(digest: str) -> pathlib.Path:
    return cache_dir() / "models" / f"{digest}.npz"


def _cache_store(digest: str, render: RenderMesh, volume: VolumeGrid, resting: RestingPoses) -> None:
    path = _cache_path(digest)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            rv=render.vertices,
            rf=render.faces,
            tris=render.meshlets.tris,
            closed=render.meshlets.closed,
            corners=render.meshlets.corners,
            n_faces=render.meshlets.n_faces,
            error=json.dumps(render.error),
            sdf=volume.sdf,
            origin=volume.origin,
            spacing=volume.spacing,
            rt=resting.transforms,
            rp=resting.probabilities,
            rs=resting.source,
        )
        tmp = path.with_suffix(f".{os.getpid()}.tmp")  # one per process: two may cache one model at once
        tmp.write_bytes(buf.getvalue())
        tmp.replace(path)  # atomic: a reader never sees half a file
    except OSError as e:
        log.warning("cannot write model cache %s: %s", path, e)


def _cache_load(digest: str):
    path = _cache_path(digest)
    if not path.exists():
        return None
    try:
        z = np.load(path, allow_pickle=False)
        meshlets = Meshlets(z["tris"], bool(z["closed"]), z["corners"], int(z["n_faces"]))
        render = RenderMesh(z["rv"], z["rf"], meshlets, json.loads(str(z["error"])))
        volume = VolumeGrid(z["sdf"], z["origin"], float(z["spacing"]))
        resting = RestingPoses(z["rt"], z["rp"], str(z["rs"]))
        return render, volume, resting
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as e:
        log.warning("ignoring unreadable model cache %s: %s", path, e)
        return None
