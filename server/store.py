"""What the service keeps: uploaded models (content-addressed, on disk under the data dir) and
registered frames (in memory, least recently used dropped first)."""

from __future__ import annotations

import collections
import hashlib
import json
import pathlib
import shutil
import threading
import uuid

from perch_jax.errors import InputError, NotFoundError
from perch_jax.geometry.models import FORMATS, ObjectModel, load_model


class ModelStore:
    """Models under ``root``/models/<id>/ (the mesh file and meta.json). The id is a digest of the
    file's bytes and the preprocessing options, so uploading the same mesh twice gives one model.
    The ObjectModel's name is its id (results name models by id); the user's name is kept in
    meta.json. Preprocessing (render mesh, distance field, resting poses) is cached on disk by
    ``perch_jax.geometry.models.load_model``."""

    def __init__(self, root: pathlib.Path):
        self.root = pathlib.Path(root) / "models"
        self.root.mkdir(parents=True, exist_ok=True)
        self._loaded: dict[str, ObjectModel] = {}
        self._lock = threading.Lock()

    def add(self, filename: str, data: bytes, *, name: str | None, units: str, symmetry: str | None, render_faces: int | None) -> dict:
        ext = pathlib.PurePath(filename or "").suffix.lower()
        if ext not in FORMATS:
            raise InputError("file", f"unsupported mesh format {ext or '(none)'!r}; use one of {', '.join(FORMATS)}")
        if not data:
            raise InputError("file", "is empty")
        opts = {"units": units, "symmetry": symmetry or "none", "render_faces": render_faces, "ext": ext}
        mid = "m-" + hashlib.sha256(data + json.dumps(opts, sort_keys=True).encode()).hexdigest()[:16]
        d = self.root / mid
        if (d / "meta.json").exists():
            return self.info(mid)
        tmp = self.root / f".{mid}.{uuid.uuid4().hex}"
        tmp.mkdir()
        try:
            (tmp / f"mesh{ext}").write_bytes(data)
            model = load_model(tmp / f"mesh{ext}", name=mid, units=units, symmetry=symmetry, render_faces=render_faces)
            meta = {"id": mid, "name": name or pathlib.PurePath(filename).stem, "file": f"mesh{ext}", "source_file": filename} | opts
            meta["summary"] = _summary(model)
            (tmp / "meta.json").write_text(json.dumps(meta))
            try:
                tmp.rename(d)  # atomic: a model is there whole or not at all
            except OSError:  # another upload of the same bytes won
                shutil.rmtree(tmp, ignore_errors=True)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        with self._lock:
            self._loaded[mid] = model
        return self.info(mid)

    def info(self, mid: str) -> dict:
        p = self.root / _safe(mid) / "meta.json"
        if not p.exists():
            raise NotFoundError("model_id", mid)
        m = json.loads(p.read_text())
        s = m["summary"]
        return {
            "id": m["id"], "name": m["name"], "units": s["units"], "diameter_m": s["diameter_m"], "extents_m": s["extents_m"],
            "faces": s["faces"], "render_faces": s["render_faces"], "resting_poses": s["resting_poses"], "symmetry": m["symmetry"],
            "source_file": m["source_file"], "content_hash": s.get("content_hash"),
        }  # fmt: skip

    def list(self) -> list[dict]:
        return [self.info(p.name) for p in sorted(self.root.iterdir()) if (p / "meta.json").exists()]

    def get(self, mid: str) -> ObjectModel:
        with self._lock:
            if mid in self._loaded:
                return self._loaded[mid]
        p = self.root / _safe(mid) / "meta.json"
        if not p.exists():
            raise NotFoundError("model_id", mid)
        m = json.loads(p.read_text())
        model = load_model(p.parent / m["file"], name=mid, units=m["units"], symmetry=m["symmetry"], render_faces=m["render_faces"])
        with self._lock:
            self._loaded[mid] = model
        return model

    def delete(self, mid: str) -> None:
        d = self.root / _safe(mid)
        if not (d / "meta.json").exists():
            raise NotFoundError("model_id", mid)
        with self._lock:
            self._loaded.pop(mid, None)
        shutil.rmtree(d)

    def __len__(self) -> int:
        return sum(1 for p in self.root.iterdir() if (p / "meta.json").exists())


def _safe(mid: str) -> str:
    """A model id as a folder name, or NotFoundError (no path tricks)."""
    if not (isinstance(mid, str) and mid.startswith("m-") and mid[2:].isalnum() and len(mid) <= 40):
        raise NotFoundError("model_id", mid)
    return mid


def _summary(model: ObjectModel) -> dict:
    s = model.summary()
    return {
        "units": s["units"], "diameter_m": round(float(model.diameter), 5), "extents_m": s["extents_m"], "faces": s["faces"],
        "render_faces": s["render_faces"], "resting_poses": s["resting_poses"], "content_hash": model.content_hash,
    }  # fmt: skip


class SceneStore:
    """Registered frames: id -> dict (observation, up, camera_from_table, and the scorer handles
    it was registered under), at most ``capacity``, the least recently used dropped first
    (``on_drop(frame)`` is called for each)."""

    def __init__(self, capacity: int, on_drop=None):
        self.capacity = capacity
        self.on_drop = on_drop or (lambda frame: None)
        self._frames: collections.OrderedDict = collections.OrderedDict()
        self._lock = threading.Lock()

    def add(self, frame: dict) -> str:
        sid = "s-" + uuid.uuid4().hex[:16]
        dropped = []
        with self._lock:
            self._frames[sid] = frame
            while len(self._frames) > self.capacity:
                dropped.append(self._frames.popitem(last=False)[1])
        for f in dropped:
            self.on_drop(f)
        return sid

    def get(self, sid: str) -> dict:
        with self._lock:
            if sid not in self._frames:
                raise NotFoundError("scene_id", sid)
            self._frames.move_to_end(sid)
            return self._frames[sid]

    def __len__(self) -> int:
        return len(self._frames)
