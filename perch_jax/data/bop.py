"""BOP datasets (https://bop.felk.cvut.cz): read scenes and ground truth, read/write results CSV.

Layout read (BOP v1/v2 "scene-wise"):

    models/models_info.json        {"<obj_id>": {"diameter": mm, ...}}  (or perch-jax's own map)
    models/obj_000001.ply          millimetres
    <split>/<scene:06d>/scene_camera.json   {"<im_id>": {"cam_K": [9], "depth_scale": s, ...}}
    <split>/<scene:06d>/scene_gt.json       {"<im_id>": [{"obj_id", "cam_R_m2c": [9], "cam_t_m2c": [3] mm}]}
    <split>/<scene:06d>/scene_gt_info.json  {"<im_id>": [{"visib_fract", "px_count_visib", ...}]}   (optional)
    <split>/<scene:06d>/depth/<im_id:06d>.png

plus one perch-jax extension written by ``perch-jax synth``: ``scene_table.json`` with the
camera-from-table transform of each image (``cam_T_table``, 16 numbers, metres).

Results CSV (BOP format): ``scene_id,im_id,obj_id,score,R,t,time`` with R row-major as 9
space-separated numbers, t in millimetres as 3, and time the seconds spent on the image (-1 when
unknown). Poses inside perch-jax are 4x4 camera-from-model transforms in metres.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import pathlib

import numpy as np

from perch_jax.errors import InputError, NotFoundError
from perch_jax.geometry.camera import Camera
from perch_jax.geometry.symmetry import Symmetry
from perch_jax.scene.depthio import check_depth_scale, read_depth

CSV_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


def _load_json(path: pathlib.Path, field: str):
    if not path.exists():
        raise InputError(field, f"missing file {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(field, f"{path} is not valid JSON: {e}") from None


ROTATION_TOLERANCE = 0.01  # |R R^T - I| accepted (and projected onto a rotation) in annotations


def pose_from_bop(R9, t3_mm, field: str = "cam_R_m2c") -> np.ndarray:
    """(4, 4) camera-from-model in metres from BOP's cam_R_m2c (9, row-major) and cam_t_m2c (mm).

    Annotations store rotations with a few digits (LM-O's driller is off orthonormal by 2e-3):
    a matrix within ROTATION_TOLERANCE of a rotation is replaced by the nearest rotation (SVD);
    anything further is refused, naming ``field``.
    """
    R = np.asarray(R9, float).reshape(3, 3)
    if not np.all(np.isfinite(R)) or np.abs(R @ R.T - np.eye(3)).max() > ROTATION_TOLERANCE or np.linalg.det(R) <= 0:
        raise InputError(field, "is not a rotation matrix (orthonormal, det +1)")
    U, _, Vt = np.linalg.svd(R)
    T = np.eye(4)
    T[:3, :3] = U @ Vt
    T[:3, 3] = np.asarray(t3_mm, float).reshape(3) / 1000.0
    return T


def pose_to_bop(T) -> tuple[list[float], list[float]]:
    T = np.asarray(T, float)
    return T[:3, :3].reshape(-1).tolist(), (T[:3, 3] * 1000.0).tolist()


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    obj_id: int
    pose: np.ndarray  # (4, 4) camera-from-model, metres
    visib_fract: float | None = None


@dataclasses.dataclass(frozen=True)
class ModelInfo:
    obj_id: int
    path: pathlib.Path
    diameter: float  # metres
    symmetry: Symmetry
    units: str = "mm"


class BopDataset:
    """A BOP dataset folder (see the module docstring)."""

    def __init__(self, root, split: str = "test"):
        self.root = pathlib.Path(root)
        if not self.root.is_dir():
            raise InputError("bop", f"no such dataset folder: {self.root}")
        self.split = split
        self.models_dir = self.root / "models"
        self._info = None

    # -- models -------------------------------------------------------------------------------

    def models_info(self) -> dict[int, ModelInfo]:
        if self._info is None:
            raw = _load_json(self.models_dir / "models_info.json", "bop.models_info")
            out = {}
            for key, v in raw.items():
                if "bop_obj_id" in v:  # perch-jax's shared map: name -> info, metres
                    oid = int(v["bop_obj_id"])
                    path = self.models_dir / f"{key}.ply"
                    units, diam = "m", float(v["diameter_m"])
                else:
                    oid = int(key)
                    path = self.models_dir / f"obj_{oid:06d}.ply"
                    units, diam = "mm", float(v["diameter"]) / 1000.0
                out[oid] = ModelInfo(oid, path, diam, _symmetry_from_bop(v), units)
            self._info = out
        return self._info

    def model_info(self, obj_id: int) -> ModelInfo:
        info = self.models_info()
        if int(obj_id) not in info:
            raise NotFoundError("obj_id", obj_id)
        mi = info[int(obj_id)]
        if not mi.path.exists():
            raise InputError("bop.models", f"model file missing: {mi.path}")
        return mi

    def load_model(self, obj_id: int, **kw):
        from perch_jax.geometry.models import load_model

        mi = self.model_info(obj_id)
        kw.setdefault("symmetry", mi.symmetry)
        return load_model(mi.path, units=mi.units, name=f"obj_{mi.obj_id:06d}", **kw)

    # -- scenes -------------------------------------------------------------------------------

    def scene_dir(self, scene_id: int) -> pathlib.Path:
        d = self.root / self.split / f"{int(scene_id):06d}"
        if not d.is_dir():
            raise NotFoundError("scene_id", scene_id)
        return d

    def scene_ids(self) -> list[int]:
        d = self.root / self.split
        if not d.is_dir():
            raise InputError("bop", f"no {self.split}/ folder in {self.root}")
        return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())

    def _scene_json(self, scene_id: int, name: str, required: bool = True):
        p = self.scene_dir(scene_id) / name
        if not p.exists() and not required:
            return None
        return _load_json(p, f"bop.{name}")

    def image_ids(self, scene_id: int) -> list[int]:
        return sorted(int(k) for k in self._scene_json(scene_id, "scene_camera.json"))

    def camera(self, scene_id: int, im_id: int) -> tuple[Camera, float]:
        """(camera, depth_scale) of an image; the size is read from its depth PNG."""
        cams = self._scene_json(scene_id, "scene_camera.json")
        c = cams.get(str(int(im_id)))
        if c is None:
            raise NotFoundError("im_id", im_id)
        if "cam_K" not in c:
            raise InputError("bop.scene_camera.json", f"image {im_id} has no cam_K")
        scale = check_depth_scale(c.get("depth_scale", 1.0), "bop.depth_scale")
        W, H = self._depth_size(scene_id, im_id)
        return Camera.from_K(c["cam_K"], W, H), scale

    def depth_path(self, scene_id: int, im_id: int) -> pathlib.Path:
        p = self.scene_dir(scene_id) / "depth" / f"{int(im_id):06d}.png"
        if not p.exists():
            raise InputError("bop.depth", f"missing depth image {p}")
        return p

    def _depth_size(self, scene_id, im_id):
        from PIL import Image

        with Image.open(self.depth_path(scene_id, im_id)) as img:
            return img.size

    def depth(self, scene_id: int, im_id: int) -> np.ndarray:
        """(H, W) float32 metres, 0 where missing."""
        _, scale = self.camera(scene_id, im_id)
        return read_depth(self.depth_path(scene_id, im_id), scale, field="bop.depth")

    def observation(self, scene_id: int, im_id: int, mask=None):
        from perch_jax.scene.observation import make_observation

        cam, _ = self.camera(scene_id, im_id)
        return make_observation(self.depth(scene_id, im_id), cam, mask=mask)

    def ground_truth(self, scene_id: int, im_id: int) -> list[GroundTruth]:
        gt = self._scene_json(scene_id, "scene_gt.json")
        entries = gt.get(str(int(im_id)))
        if entries is None:
            raise NotFoundError("im_id", im_id)
        info = self._scene_json(scene_id, "scene_gt_info.json", required=False) or {}
        infos = info.get(str(int(im_id)), [])
        out = []
        for i, e in enumerate(entries):
            vf = infos[i].get("visib_fract") if i < len(infos) else None
            out.append(GroundTruth(int(e["obj_id"]), pose_from_bop(e["cam_R_m2c"], e["cam_t_m2c"]), vf))
        return out

    def table(self, scene_id: int, im_id: int) -> np.ndarray | None:
        """camera-from-table (4, 4) metres, if the dataset records it (perch-jax synth does)."""
        t = self._scene_json(scene_id, "scene_table.json", required=False)
        if t is None or str(int(im_id)) not in t:
            return None
        return np.asarray(t[str(int(im_id))]["cam_T_table"], float).reshape(4, 4)


def _symmetry_from_bop(info: dict) -> Symmetry:
    """A Symmetry from BOP's models_info (symmetries_continuous / symmetries_discrete)."""
    if "symmetry" in info:  # perch-jax extension
        return Symmetry.parse(info["symmetry"])
    cont = info.get("symmetries_continuous") or []
    if cont:
        return Symmetry("continuous", tuple(cont[0]["axis"]))
    disc = info.get("symmetries_discrete") or []
    if disc:
        # n discrete symmetries about one axis: the rotation axis of the first one, order n + 1.
        T = np.asarray(disc[0], float).reshape(4, 4)
        w, v = np.linalg.eig(T[:3, :3])
        axis = np.real(v[:, np.argmin(np.abs(w - 1))])
        return Symmetry("discrete", tuple(axis), len(disc) + 1)
    return Symmetry()


def symmetry_to_bop(sym: Symmetry) -> dict:
    if sym.kind == "continuous":
        return {"symmetries_continuous": [{"axis": list(sym.axis), "offset": [0, 0, 0]}]}
    if sym.kind == "discrete":
        out = []
        for R in sym.rotations()[1:]:
            T = np.eye(4)
            T[:3, :3] = R
            out.append(T.reshape(-1).tolist())
        return {"symmetries_discrete": out}
    return {}


# ----------------------------------------------------------------------------------------------
# Results CSV


@dataclasses.dataclass
class Estimate:
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    pose: np.ndarray  # (4, 4) camera-from-model, metres
    time: float = -1.0


def results_csv(estimates) -> str:
    """Estimates as the text of a BOP results CSV."""
    f = io.StringIO(newline="")
    w = csv.writer(f)
    w.writerow(CSV_HEADER)
    for e in estimates:
        R, t = pose_to_bop(e.pose)
        w.writerow(
            [
                int(e.scene_id),
                int(e.im_id),
                int(e.obj_id),
                f"{e.score:.6f}",
                " ".join(f"{x:.9g}" for x in R),
                " ".join(f"{x:.6f}" for x in t),
                f"{e.time:.4f}",
            ]
        )
    return f.getvalue()


def write_results(path, estimates) -> None:
    """Write estimates as a BOP results CSV (atomically: a reader never sees half a file)."""
    p = pathlib.Path(path)
    tmp = p.with_suffix(p.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        f.write(results_csv(estimates))
    tmp.replace(p)


def read_results(path) -> list[Estimate]:
    p = pathlib.Path(path)
    if not p.exists():
        raise InputError("results", f"no such file: {p}")
    out = []
    with open(p, newline="") as f:
        r = csv.reader(f)
        header = next(r, None)
        if header is None or [h.strip() for h in header] != CSV_HEADER:
            raise InputError("results", f"{p.name}: expected the header {','.join(CSV_HEADER)}, got {header}")
        for n, row in enumerate(r, start=2):
            if not row:
                continue
            if len(row) != 7:
                raise InputError("results", f"{p.name} line {n}: expected 7 columns, got {len(row)}")
            try:
                R = [float(x) for x in row[4].split()]
                t = [float(x) for x in row[5].split()]
            except ValueError:
                raise InputError("results", f"{p.name} line {n}: cannot parse {row}") from None
            if len(R) != 9 or len(t) != 3:
                raise InputError("results", f"{p.name} line {n}: R needs 9 numbers and t 3")
            pose = pose_from_bop(R, t, field=f"results ({p.name} line {n}): R")
            try:
                out.append(Estimate(int(row[0]), int(row[1]), int(row[2]), float(row[3]), pose, float(row[6])))
            except ValueError:
                raise InputError("results", f"{p.name} line {n}: cannot parse {row}") from None
    return out
