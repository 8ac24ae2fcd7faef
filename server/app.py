"""App factory: ``uvicorn server.app:create_app --factory`` (or ``perch-jax serve``).

Routes are thin: each decodes its request (server.schemas, server.frames), calls the library
(perch_jax) and encodes the answer. Bad input is a 4xx whose body names the field, with the
library's own InputError message; an unknown id is a 404.
"""

from __future__ import annotations

import threading
import time

import jax
import numpy as np
from fastapi import FastAPI, File, Form, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from prometheus_client import generate_latest
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

import perch_jax
from perch_jax.errors import InputError, NotFoundError
from server import arrays, frames
from server import schemas as S
from server.metrics import Metrics
from server.settings import Settings
from server.store import ModelStore, SceneStore


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    app = FastAPI(title="perch-jax", version=perch_jax.__version__, description="Multi-object pose estimation by deliberative perception")
    models = ModelStore(settings.data_dir)
    scenes = SceneStore(settings.max_scenes, on_drop=lambda f: _forget(f))
    metrics = Metrics()
    state = {"running": 0}
    lock = threading.Lock()
    scorer_box: dict = {}

    def scorer():
        from perch_jax.scoring.scorer import Scorer

        with lock:
            if "s" not in scorer_box:
                scorer_box["s"] = Scorer()
            return scorer_box["s"]

    app.state.settings, app.state.models, app.state.scenes, app.state.metrics = settings, models, scenes, metrics

    @app.exception_handler(InputError)
    async def _input_error(request: Request, e: InputError):
        return JSONResponse({"field": e.field, "message": e.message}, status_code=422)

    @app.exception_handler(NotFoundError)
    async def _not_found(request: Request, e: NotFoundError):
        return JSONResponse({"field": e.field, "message": str(e)}, status_code=404)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, e: StarletteHTTPException):  # unknown routes, wrong methods
        return JSONResponse({"field": None, "message": str(e.detail)}, status_code=e.status_code, headers=getattr(e, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, e: RequestValidationError):
        errs = e.errors()
        first = errs[0] if errs else {}
        field = ".".join(str(x) for x in first.get("loc", ()) if x not in ("body", "query", "path"))
        return JSONResponse(
            {"field": field or None, "message": first.get("msg", "invalid request"), "errors": _plain(errs)}, status_code=422
        )

    @app.middleware("http")
    async def _guard(request: Request, call_next):
        t0 = time.perf_counter()
        route = request.url.path
        n = request.headers.get("content-length")
        if n is not None and (not n.isdigit() or int(n) > settings.max_request_bytes):
            resp = JSONResponse({"field": "body", "message": f"request body over {settings.max_request_bytes} bytes"}, status_code=413)
        elif settings.api_key and route.startswith("/v1/") and request.headers.get("x-api-key") != settings.api_key:
            resp = JSONResponse({"field": "X-API-Key", "message": "missing or wrong API key"}, status_code=401)
        else:
            resp = await call_next(request)
        key = request.scope.get("route").path if request.scope.get("route") is not None else "other"
        metrics.requests.labels(key, str(resp.status_code)).inc()
        metrics.latency.labels(key).observe(time.perf_counter() - t0)
        return resp

    @app.get("/healthz")
    def healthz() -> dict:
        return {"status": "ok"}

    @app.get("/v1/health", response_model=S.Health)
    def health() -> S.Health:
        devs = jax.devices()
        return S.Health(
            status="ok", version=perch_jax.__version__, jax=jax.__version__, backend=jax.default_backend(),
            devices=[f"{d.platform}:{d.device_kind}" for d in devs], queue_depth=state["running"], models=len(models), scenes=len(scenes),
        )  # fmt: skip

    @app.get("/metrics")
    def prometheus() -> Response:
        metrics.queue.set(state["running"])
        return Response(generate_latest(metrics.registry), media_type="text/plain; version=0.0.4")

    # -- models ----------------------------------------------------------------------------

    @app.post("/v1/models", response_model=S.ModelInfo, status_code=201)
    async def upload_model(
        file: UploadFile = File(..., description="mesh file: OBJ, PLY, STL, GLB, GLTF or OFF"),
        name: str | None = Form(None),
        units: str = Form("auto", description='"m", "mm" or "auto"'),
        symmetry: str | None = Form(None, description='"none", "continuous[:x,y,z]", "discrete:n[:x,y,z]"'),
        render_faces: int | None = Form(1000),
    ) -> dict:
        data = await file.read(settings.max_upload_bytes + 1)
        if len(data) > settings.max_upload_bytes:
            raise InputError("file", f"over the limit of {settings.max_upload_bytes} bytes")
        if units not in ("m", "mm", "auto"):
            raise InputError("units", f'must be "m", "mm" or "auto", got {units!r}')
        return await run_in_threadpool(
            models.add, file.filename or "", data, name=name, units=units, symmetry=symmetry, render_faces=render_faces
        )

    @app.get("/v1/models", response_model=list[S.ModelInfo])
    def list_models() -> list:
        return models.list()

    @app.get("/v1/models/{model_id}", response_model=S.ModelInfo)
    def get_model(model_id: str) -> dict:
        return models.info(model_id)

    @app.delete("/v1/models/{model_id}", status_code=204)
    def delete_model(model_id: str) -> Response:
        models.delete(model_id)
        return Response(status_code=204)

    # -- frames and scoring ----------------------------------------------------------------

    @app.post("/v1/scenes", response_model=S.SceneInfo, status_code=201)
    def add_scene(frame: S.Frame) -> S.SceneInfo:
        f = frames.from_request(frame, settings.max_image_pixels)
        sid = scenes.add(f | {"handles": {}})
        obs = f["observation"]
        return S.SceneInfo(id=sid, width=obs.camera.width, height=obs.camera.height, valid_pixels=int(obs.valid.sum()))

    @app.post("/v1/score", response_model=S.ScoreResponse)
    def score(req: S.ScoreRequestIn) -> S.ScoreResponse:
        from perch_jax.scoring.scorer import Placement, ScoreRequest, edge_cost

        f = scenes.get(req.scene_id)
        poses = arrays.decode(req.poses, "poses", 16 * settings.max_score_batch)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
            raise InputError("poses", f"must be (B, 4, 4) with B >= 1, got shape {list(poses.shape)}")
        if len(req.model_ids) not in (1, len(poses)):
            raise InputError("model_ids", f"give one id, or one per pose ({len(poses)}), got {len(req.model_ids)}")
        sc = scorer()
        for mid in dict.fromkeys([*req.model_ids, *(p.model_id for p in req.parent)]):
            sc.add_model(models.get(mid), mid)
        handle = _scene_handle(sc, f, req.delta, req.scoring_width)
        parent = [Placement.of(p.model_id, p.pose) for p in req.parent]
        ids = req.model_ids * len(poses) if len(req.model_ids) == 1 else req.model_ids
        res = sc.score(ScoreRequest(handle, ids, poses.astype(np.float64), parent, clutter=req.clutter, residual=req.residual))
        metrics.batch.observe(len(poses))
        cost = edge_cost(
            res.counts, alpha=req.alpha if req.clutter else None, normalize=req.normalize, residual=res.residual, n_observed=res.n_observed
        )
        return S.ScoreResponse(
            counts={k: arrays.encode(np.asarray(v, np.int32)) for k, v in res.counts.items()}, cost=arrays.encode(np.asarray(cost, np.float32)),
            residual=None if res.residual is None else arrays.encode(np.asarray(res.residual, np.int32)),
            n_observed=res.n_observed, window_exact=res.window_exact, seconds=res.stats["seconds"],
        )  # fmt: skip

    def _scene_handle(sc, f, delta, width):
        """The scorer's handle of a registered frame at (delta, width), registered on first use."""
        key = (float(delta), int(width))
        with lock:
            h = f["handles"].get(key)
            if h is None:
                h = f["handles"][key] = sc.add_scene(f["observation"], delta=delta, scoring_width=width)
        return h

    def _forget(f):  # a frame dropped from the store: its scorer scenes go too
        if "s" in scorer_box:
            for h in f["handles"].values():
                scorer_box["s"].drop_scene(h)

    # -- estimation ------------------------------------------------------------------------

    @app.post("/v1/estimate", response_model=S.EstimateResponse)
    def estimate(req: S.EstimateRequest) -> dict:
        from perch_jax import EstimatorConfig
        from perch_jax import estimate as run

        if (req.frame is None) == (req.scene_id is None):
            raise InputError("frame", "give exactly one of frame and scene_id")
        f = frames.from_request(req.frame, settings.max_image_pixels) if req.frame is not None else scenes.get(req.scene_id)
        opts = req.config.model_dump(exclude_none=True)
        if "alpha_sweep" in opts:
            opts["alpha_sweep"] = tuple(opts["alpha_sweep"])
        tl = opts.get("time_limit", EstimatorConfig().time_limit)
        if tl is None or tl > settings.max_time_limit:
            raise InputError("config.time_limit", f"must be at most {settings.max_time_limit} s on this server, got {tl}")
        cfg = EstimatorConfig(**opts)
        objs = [models.get(m) for m in req.objects]
        with lock:
            state["running"] += 1
        try:
            res = run(f["observation"], objs, cfg, camera_from_table=f["camera_from_table"], up=f["up"])
        finally:
            with lock:
                state["running"] -= 1
        out = res.to_dict()
        out["bound"] = out["bound"] if np.isfinite(out["bound"]) else None
        return _finite(out)

    return app


def _finite(x):
    """JSON has no inf or NaN: they become null."""
    if isinstance(x, float):
        return x if np.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _plain(errs):
    return [{k: (v if isinstance(v, (str, int, float, list, type(None))) else str(v)) for k, v in e.items() if k != "ctx"} for e in errs]
