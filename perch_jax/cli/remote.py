"""The CLI over the service (``perch-jax estimate --server``, ``submit``, ``job``): a BOP folder's
models and frames uploaded through the SDK (perch_jax_client), answers written as BOP results."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from perch_jax.errors import InputError


def client(url: str):
    try:
        from perch_jax_client import Client
    except ImportError:
        raise InputError("server", "the SDK is not installed: pip install -e clients/python") from None
    return Client(url)


def remote_scorer(url: str):
    """A scorer session on the service at ``url`` (perch_jax_client.RemoteScorer)."""
    try:
        from perch_jax_client.remote import RemoteScorer
    except ImportError:
        raise InputError("remote_scorer", "the SDK is not installed: pip install -e clients/python") from None
    return RemoteScorer(url)


def options(cfg) -> dict:
    """An EstimatorConfig as the service's ``config`` (every field; detections as dicts)."""
    d = dataclasses.asdict(cfg)
    d["alpha_sweep"] = list(cfg.alpha_sweep) if cfg.alpha_sweep else None
    if cfg.detections:
        d["detections"] = [dataclasses.asdict(x) if dataclasses.is_dataclass(x) else dict(x) for x in cfg.detections]
    return d


def upload_models(c, ds, obj_ids) -> dict:
    """obj_id -> the server's model id, each model of the dataset uploaded once (the same bytes
    and options give the same id, so uploading again is cheap)."""
    out = {}
    for oid in dict.fromkeys(obj_ids):
        mi = ds.model_info(oid)
        out[oid] = c.upload_model(mi.path, name=f"obj_{oid:06d}", units=mi.units, symmetry=mi.symmetry.spec())["id"]
    return out


def frame_of(c, ds, scene_id: int, im_id: int, mask=None, up=None, camera_from_table=None) -> dict:
    cam, scale = ds.camera(scene_id, im_id)
    k = {"fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy, "width": cam.width, "height": cam.height}
    png = pathlib.Path(ds.depth_path(scene_id, im_id))
    if png.suffix.lower() != ".png":
        raise InputError("bop", f"{png.name}: the service takes 16-bit PNG depth")
    return c.frame(k, depth_png=png.read_bytes(), depth_scale=scale, mask=mask, up=up, camera_from_table=camera_from_table)


def estimate_remote(url, ds, scene_id, im_id, obj_ids, cfg, mask=None, **table):
    """(result dict, [Estimate], seconds) of one image estimated by the service at ``url``."""
    import time

    from perch_jax.data.bop import Estimate

    with client(url) as c:
        ids = upload_models(c, ds, obj_ids)
        f = frame_of(c, ds, scene_id, im_id, mask=mask, **table)
        t0 = time.perf_counter()
        res = c.estimate([ids[o] for o in obj_ids], frame=f, config=options(cfg))
        dt = time.perf_counter() - t0
    back = {v: k for k, v in ids.items()}
    res["stats"]["not_found"] = [f"obj_{back[m]:06d}" if m in back else m for m in res["stats"].get("not_found", [])]
    ests = [
        Estimate(scene_id, im_id, back[o["model"]], float(1.0 / (1.0 + max(o["cost"], 0.0))) if o["cost"] is not None else 0.0, np.asarray(o["pose"]), dt)
        for o in res["objects"]
    ]  # fmt: skip
    return res, ests, dt
