"""App factory: ``uvicorn server.app:create_app --factory`` (or ``perch-jax serve``).

Routes are thin: each decodes its request (server.schemas, server.frames), calls the library
(perch_jax) and encodes the answer. Bad input is a 4xx whose body names the field, with the
library's own InputError message; an unknown id is a 404.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import json
import pathlib
import threading
import time

import jax
import numpy as np
from fastapi import FastAPI, File, Form, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, Response, StreamingResponse
from prometheus_client import generate_latest
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

import perch_jax
from perch_jax.errors import Busy, DeviceFull, InputError, NotFoundError
from server import arrays, frames
from server import schemas as S
from server.jobs import JobStore, Worker, check_state
from server.metrics import Metrics
from server.rpc import Sessions
from server.settings import Settings
from server.store import ModelStore, SceneStore


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    jobs = JobStore(settings.data_dir)
    worker_box: dict = {}

    @contextlib.asynccontextmanager
    async def lifespan(app):
        worker_box["w"] = w = Worker(jobs, _job_frame)
        w.start()
        yield
        w.stop()

    app = FastAPI(
        title="perch-jax",
        version=perch_jax.__version__,
        description="Multi-object pose estimation by deliberative perception",
        lifespan=lifespan,
    )
    models = ModelStore(settings.data_dir)
    scenes = SceneStore(settings.max_scenes, on_drop=lambda f: _forget(f))
    metrics = Metrics()
    state = {"running": 0, "waiting": 0}
    lock = threading.Lock()
    slots = threading.BoundedSemaphore(max(1, settings.max_running))
    scorer_box: dict = {}
    dev_lock = threading.RLock()

    def device():
        """The one Device of this process: every search's scoring shares its device calls."""
        from perch_jax.scoring.device import Device

        with dev_lock:
            if "d" not in scorer_box:
                scorer_box["d"] = Device(
                    max_wait=settings.batch_wait, max_pending=settings.max_queued_hypotheses,
                    on_request=metrics.scoring_call, on_call=metrics.device_batch,
                )  # fmt: skip
            return scorer_box["d"]

    def new_scorer():
        from perch_jax.scoring.scorer import Scorer

        return Scorer(device=device())

    def scorer():  # /v1/score's, over the registered frames
        with dev_lock:
            if "s" not in scorer_box:
                scorer_box["s"] = new_scorer()
            return scorer_box["s"]

    sessions = Sessions(settings.max_scorer_sessions, models, new_scorer)
    app.state.settings, app.state.models, app.state.scenes, app.state.metrics = settings, models, scenes, metrics

    @app.exception_handler(InputError)
    async def _input_error(request: Request, e: InputError):
        return JSONResponse({"field": e.field, "message": e.message}, status_code=422)

    @app.exception_handler(NotFoundError)
    async def _not_found(request: Request, e: NotFoundError):
        return JSONResponse({"field": e.field, "message": str(e)}, status_code=404)

    @app.exception_handler(Busy)
    async def _busy(request: Request, e: Busy):  # too many estimates waiting for a turn
        return JSONResponse({"field": None, "message": str(e)}, status_code=429, headers={"Retry-After": str(e.retry_after)})

    @app.exception_handler(DeviceFull)
    async def _full(request: Request, e: DeviceFull):  # the device's queue of scoring work is full
        return JSONResponse({"field": None, "message": str(e)}, status_code=503, headers={"Retry-After": str(e.retry_after)})

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, e: StarletteHTTPException):  # unknown routes, wrong methods
        field = "body" if e.status_code == 413 else None
        return JSONResponse({"field": field, "message": str(e.detail)}, status_code=e.status_code, headers=getattr(e, "headers", None))

    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, e: RequestValidationError):
        errs = e.errors()
        first = errs[0] if errs else {}
        field = ".".join(str(x) for x in first.get("loc", ()) if x not in ("body", "query", "path"))
        return JSONResponse(
            {"field": field or None, "message": first.get("msg", "invalid request"), "errors": _plain(errs)}, status_code=422
        )

    app.add_middleware(BodyLimit, limit=settings.max_request_bytes)

    @app.middleware("http")
    async def _guard(request: Request, call_next):
        t0 = time.perf_counter()
        route = request.url.path
        n = request.headers.get("content-length")
        if n is not None and (not n.isdigit() or int(n) > settings.max_request_bytes):
            resp = JSONResponse({"field": "body", "message": f"request body over {settings.max_request_bytes} bytes"}, status_code=413)
        elif (
            settings.api_key
            and route.startswith("/v1/")
            and not hmac.compare_digest(request.headers.get("x-api-key", "").encode(), settings.api_key.encode())
        ):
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
            devices=[f"{d.platform}:{d.device_kind}" for d in devs], queue_depth=state["running"] + state["waiting"], models=len(models), scenes=len(scenes),
        )  # fmt: skip

    @app.get("/metrics")
    def prometheus() -> Response:
        metrics.queue.set(state["running"] + state["waiting"])
        counts = jobs.counts()
        for st in ("queued", "running", "done", "cancelled", "failed"):
            metrics.jobs.labels(st).set(counts.get(st, 0))
        return Response(generate_latest(metrics.registry), media_type="text/plain; version=0.0.4")

    # -- models ----------------------------------------------------------------------------

    @app.post("/v1/models", response_model=S.ModelInfo, status_code=201)
    async def upload_model(
        file: UploadFile = File(..., description="mesh file: OBJ, PLY, STL, GLB, GLTF or OFF"),
        name: str | None = Form(None),
        units: str = Form("auto", description='"m", "mm" or "auto"'),
        symmetry: str | None = Form(None, description='"none", "continuous[:x,y,z]", "discrete:n[:x,y,z]"'),
        render_faces: str = Form("1000", description='decimate the render mesh to about this many faces; "none": render it as it is'),
    ) -> dict:
        data = await file.read(settings.max_upload_bytes + 1)
        if len(data) > settings.max_upload_bytes:
            raise InputError("file", f"over the limit of {settings.max_upload_bytes} bytes")
        if units not in ("m", "mm", "auto"):
            raise InputError("units", f'must be "m", "mm" or "auto", got {units!r}')
        if render_faces.strip().lower() == "none":
            faces = None
        elif render_faces.strip().isascii() and render_faces.strip().isdigit():  # not "³": int() refuses it
            faces = int(render_faces)
        else:
            raise InputError("render_faces", f'must be a whole number or "none", got {render_faces!r}')
        return await run_in_threadpool(models.add, file.filename or "", data, name=name, units=units, symmetry=symmetry, render_faces=faces)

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

    def _poses(cands: S.Candidates, field: str = "poses") -> np.ndarray:
        poses = arrays.decode(cands.poses, field, 16 * settings.max_score_batch)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
            raise InputError(field, f"must be (B, 4, 4) with B >= 1, got shape {list(poses.shape)}")
        if len(cands.model_ids) not in (1, len(poses)):
            raise InputError(
                field.replace("poses", "model_ids"), f"give one id, or one per pose ({len(poses)}), got {len(cands.model_ids)}"
            )
        return poses

    def _score(sc, handle: str, model_ids: list[str], parent: list, poses: np.ndarray, opts: S.ScoreOptions, model_of=None):
        """(ScoreResult, (B,) edge costs) of candidates (one model id or one per (B, 4, 4) pose,
        added to ``parent`` PlacementIn's) in scene ``handle`` of scorer ``sc``; models from the
        store, or ``model_of(id)``."""
        from perch_jax.scoring.scorer import Placement, ScoreRequest, edge_cost

        for mid in dict.fromkeys([*model_ids, *(p.model_id for p in parent)]):
            sc.add_model((model_of or models.get)(mid), mid)
        parent = [Placement.of(p.model_id, p.pose) for p in parent]
        ids = model_ids * len(poses) if len(model_ids) == 1 else model_ids
        res = sc.score(ScoreRequest(handle, ids, poses.astype(np.float64), parent, clutter=opts.clutter, residual=opts.residual))
        cost = edge_cost(
            res.counts,
            alpha=opts.alpha if opts.clutter else None,
            normalize=opts.normalize,
            residual=res.residual,
            n_observed=res.n_observed,
        )
        return res, cost

    @app.post("/v1/score", response_model=S.ScoreResponse)
    def score(req: S.ScoreRequestIn) -> S.ScoreResponse:
        f = scenes.get(req.scene_id)
        poses = _poses(req)
        sc = scorer()
        for mid in dict.fromkeys([*req.model_ids, *(p.model_id for p in req.parent)]):
            models.info(mid)  # unknown ids: 404 before the frame is registered
        handle = _scene_handle(sc, f, req.delta, req.scoring_width)
        res, cost = _score(sc, handle, req.model_ids, req.parent, poses, req)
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

    # -- the scorer, remotely (perch_jax_client.RemoteScorer) ---------------------------------

    @app.post("/v1/scorer", response_model=S.ScorerSession, status_code=201)
    def open_session() -> dict:
        return {"session": sessions.open()}

    @app.delete("/v1/scorer/{session}", status_code=204)
    def close_session(session: str) -> Response:
        sessions.close(session)
        return Response(status_code=204)

    @app.post("/v1/scorer/{session}/{method}")
    def scorer_call(session: str, method: str, call: S.ScorerCall) -> JSONResponse:
        """``Scorer.<method>(*args, **kwargs)`` in the session's scorer; the answer in wire form."""
        out = sessions.call(session, method, call.model_dump(), 16 * settings.max_score_batch * 64)
        return JSONResponse(out)

    # -- estimation ------------------------------------------------------------------------

    def _config(options: S.EstimatorOptions):
        from perch_jax import EstimatorConfig

        opts = options.model_dump(exclude_none=True)
        if "alpha_sweep" in opts:
            opts["alpha_sweep"] = tuple(opts["alpha_sweep"])
        tl = opts.get("time_limit", EstimatorConfig().time_limit)
        if tl is None or tl > settings.max_time_limit:
            raise InputError("config.time_limit", f"must be at most {settings.max_time_limit} s on this server, got {tl}")
        cfg = EstimatorConfig(**opts)
        cfg.validate()
        return cfg

    @contextlib.contextmanager
    def turn(queue: bool):
        """A turn on the device: at most ``max_running`` estimates at once. A request (``queue``)
        waits behind at most ``max_waiting`` others, else Busy (429, Retry-After); job frames
        always wait."""
        with lock:
            if queue and state["waiting"] >= settings.max_waiting:
                raise Busy(f"{state['waiting']} estimates are waiting; try again later", retry_after=max(1, 5 * state["waiting"]))
            state["waiting"] += 1
        slots.acquire()
        with lock:
            state["waiting"] -= 1
            state["running"] += 1
        try:
            yield
        finally:
            with lock:
                state["running"] -= 1
            slots.release()

    def _estimate(f: dict, objects: list[str], cfg, queue: bool = True, on_incumbent=None, ransac=None) -> dict:
        from perch_jax import estimate as run

        objs = [models.get(m) for m in objects]
        with turn(queue):
            res = run(
                f["observation"],
                objs,
                cfg,
                camera_from_table=f["camera_from_table"],
                up=f["up"],
                scorer=new_scorer(),
                on_incumbent=on_incumbent,
                **(ransac or {}),
            )
        return _finite(res.to_dict())

    def _ransac_inputs(req: S.EstimateRequest | S.UploadedFrame, f: dict) -> dict:
        """The request's (or a job frame's) correspondences and candidates, checked (InputError naming the field)."""
        from perch_jax.estimation.correspondences import from_json, read_candidates

        out = {}
        if req.correspondences:
            items = [c.model_dump(exclude_none=True) for c in req.correspondences]
            obs = f["observation"]
            out["correspondences"] = from_json(items, obs.depth, obs.camera)
        if req.candidates:
            out["candidates"] = read_candidates(req.candidates)
        return out

    @app.post("/v1/estimate", response_model=S.EstimateResponse)
    def estimate(req: S.EstimateRequest) -> dict:
        if (req.frame is None) == (req.scene_id is None):
            raise InputError("frame", "give exactly one of frame and scene_id")
        cfg = _config(req.config)
        f = frames.from_request(req.frame, settings.max_image_pixels) if req.frame is not None else scenes.get(req.scene_id)
        return _estimate(f, req.objects, cfg, ransac=_ransac_inputs(req, f))

    # -- jobs ------------------------------------------------------------------------------

    def _bop_root(rel: str) -> pathlib.Path:
        if "\x00" in rel:  # the OS takes no NUL in a path (resolve() would raise ValueError)
            raise InputError("bop", "must be a folder name with no NUL character")
        base = pathlib.Path(settings.data_dir).resolve()
        root = (base / rel).resolve()
        if base not in root.parents and root != base:
            raise InputError("bop", "must be a folder inside the server's data dir")
        if not (root / "models").is_dir():
            raise InputError("bop", f"{rel!r} is not a BOP dataset under the data dir (no models/ folder)")
        return root

    def _score_frame(spec: dict, frame: dict) -> dict:
        """One frame of a scoring job: every candidate's cost and counts (lists, in order)."""
        opts = S.ScoreOptions(**spec.get("score", {}))
        sc = new_scorer()
        if "bop" in frame:
            from perch_jax.data.bop import BopDataset

            ds = BopDataset(_bop_root(frame["bop"]))
            s, i = frame["scene_id"], frame["im_id"]
            gts = [g for g in ds.ground_truth(s, i) if not frame["obj_ids"] or g.obj_id in frame["obj_ids"]]
            if not gts:
                raise InputError("obj_ids", f"image {s}/{i} has none of these objects in its ground truth")
            loaded = {f"obj_{g.obj_id:06d}": ds.load_model(g.obj_id) for g in gts}
            ids, parent, poses = [f"obj_{g.obj_id:06d}" for g in gts], [], np.stack([g.pose for g in gts])
            obs, extra = ds.observation(s, i), {"obj_ids": [g.obj_id for g in gts]}
            model_of = loaded.__getitem__
        else:
            u = S.ScoreFrame(**frame)
            ids, parent, poses, model_of = u.model_ids, u.parent, _poses(u), None
            s, i, extra = u.scene_id, u.im_id, {}
            obs = frames.from_request(u.frame, settings.max_image_pixels)["observation"]
        handle = sc.add_scene(obs, delta=opts.delta, scoring_width=opts.scoring_width)
        with turn(queue=False):
            res, cost = _score(sc, handle, ids, parent, poses, opts, model_of)
        ids = ids * len(poses) if len(ids) == 1 else ids
        return _finite(
            {"scene_id": s, "im_id": i, "model_ids": ids, "cost": [float(c) for c in cost]}
            | extra
            | {
                "counts": {k: [int(x) for x in v] for k, v in res.counts.items()},
                "n_observed": res.n_observed,
                "window_exact": res.window_exact,
            }
            | ({"residual": [int(x) for x in res.residual]} if res.residual is not None else {})
        )

    def _job_frame(spec: dict, frame: dict, emit) -> dict:
        """One frame of a job (the worker's call): its answer as JSON, with BOP result rows
        (``estimates``: obj_id, score 1 / (1 + edge cost), pose, time); its anytime incumbents
        are emitted as ``incumbent`` events as the search finds them. Scoring jobs: _score_frame."""
        if spec.get("kind") == "score":
            return _score_frame(spec, frame)
        cfg = _config(S.EstimatorOptions(**spec["config"]))

        def incumbent(d):
            emit("incumbent", _finite(d))

        t0 = time.perf_counter()
        if "bop" in frame:
            from perch_jax.data.bop import BopDataset
            from perch_jax.estimation.dataset import estimate_image

            ds = BopDataset(_bop_root(frame["bop"]))
            s, i = frame["scene_id"], frame["im_id"]
            ids = frame["obj_ids"] or [g.obj_id for g in ds.ground_truth(s, i)]
            with turn(queue=False):
                res, ests, dt = estimate_image(ds, s, i, ids, cfg, scorer=new_scorer(), on_incumbent=incumbent)
            rows = [{"obj_id": e.obj_id, "score": e.score, "pose": e.pose.tolist(), "time": e.time} for e in ests]
            return _finite({"scene_id": s, "im_id": i, "status": res.status, "cost": res.cost, "estimates": rows})
        u = S.UploadedFrame(**frame)
        f = frames.from_request(u.frame, settings.max_image_pixels)
        out = _estimate(f, u.objects, cfg, queue=False, on_incumbent=incumbent, ransac=_ransac_inputs(u, f))
        dt = time.perf_counter() - t0
        obj_of = dict(zip(u.objects, u.obj_ids or [0] * len(u.objects)))
        rows = [
            {"obj_id": obj_of[o["model"]], "score": 1.0 / (1.0 + max(o["cost"], 0.0)) if o["cost"] is not None else 0.0, "pose": o["pose"], "time": dt}
            for o in out["objects"]
        ]  # fmt: skip
        return {"scene_id": u.scene_id, "im_id": u.im_id, "status": out["status"], "cost": out["cost"], "estimates": rows, "result": out}

    @app.post("/v1/jobs", response_model=S.JobInfo, status_code=201)
    def submit(req: S.JobRequest) -> dict:
        uploaded = req.frames if req.kind == "estimate" else req.score_frames
        other = "frames" if req.kind == "estimate" else "score_frames"
        if (req.bop is None) == (uploaded is None):
            raise InputError("bop", f"give exactly one of bop (a folder under the data dir) and {other} for a job of kind {req.kind!r}")
        wrong = req.score_frames if req.kind == "estimate" else req.frames
        if wrong is not None:
            raise InputError("score_frames" if req.kind == "estimate" else "frames", f"not for a job of kind {req.kind!r}")
        _config(req.config)  # bad options fail now, not in every frame
        spec = {"kind": req.kind, "config": req.config.model_dump(exclude_none=True), "score": req.score.model_dump()}
        if req.kind == "score":
            if not 0.0005 <= req.score.delta <= 0.05:
                raise InputError("score.delta", f"must be between 0.5 mm and 50 mm (in metres), got {req.score.delta!r}")
        if req.bop is not None:
            from perch_jax.data.bop import BopDataset

            ds = BopDataset(_bop_root(req.bop))
            scene_ids = ds.scene_ids() if req.scene_ids is None else req.scene_ids
            todo = [{"bop": req.bop, "scene_id": s, "im_id": i, "obj_ids": req.obj_ids} for s in scene_ids for i in ds.image_ids(s)]
            spec |= {"bop": req.bop, "scene_ids": req.scene_ids, "obj_ids": req.obj_ids}
        elif req.kind == "score":
            for k, u in enumerate(req.score_frames):  # check every frame, model and pose array now
                frames.from_request(u.frame, settings.max_image_pixels)
                for m in dict.fromkeys([*u.model_ids, *(p.model_id for p in u.parent)]):
                    models.info(m)
                _poses(u, f"score_frames.{k}.poses")
            todo = [u.model_dump() for u in req.score_frames]
        else:
            for k, u in enumerate(req.frames):  # check every frame and model now
                frames.from_request(u.frame, settings.max_image_pixels)
                for m in u.objects:
                    models.info(m)
                if u.obj_ids is not None and len(u.obj_ids) != len(u.objects):
                    raise InputError(f"frames.{k}.obj_ids", f"give one per object ({len(u.objects)}), got {len(u.obj_ids)}")
            todo = [u.model_dump() for u in req.frames]
        if not todo:
            raise InputError("scene_ids", "selects no images")
        jid = jobs.create(spec, todo)
        if "w" in worker_box:
            worker_box["w"].wake()
        return jobs.get(jid)

    @app.get("/v1/jobs", response_model=list[S.JobInfo])
    def list_jobs(state: str | None = None, limit: int = 100) -> list:
        check_state(state)
        if not 1 <= limit <= 1000:
            raise InputError("limit", f"must be between 1 and 1000, got {limit}")
        return [j for j in jobs.list(limit) if state is None or j["state"] == state]

    @app.get("/v1/jobs/{job_id}", response_model=S.JobInfo)
    def job(job_id: str) -> dict:
        return jobs.get(job_id)

    @app.get("/v1/jobs/{job_id}/result", responses={200: {"content": {"application/json": {}, "text/csv": {}}}})
    def job_result(job_id: str, request: Request):
        out = jobs.results(job_id)
        if "text/csv" in request.headers.get("accept", "") and jobs.get(job_id)["spec"].get("kind") == "score":
            lines = ["scene_id,im_id,index,model_id,cost"]
            for r in out:
                if r["ok"]:
                    lines += [
                        f"{r['scene_id']},{r['im_id']},{k},{m},{'' if c is None else f'{c:.6f}'}"
                        for k, (m, c) in enumerate(zip(r["model_ids"], r["cost"]))
                    ]
            return PlainTextResponse("\n".join(lines) + "\n", media_type="text/csv")
        if "text/csv" in request.headers.get("accept", ""):
            from perch_jax.data.bop import Estimate, results_csv

            rows = [
                Estimate(r["scene_id"], r["im_id"], e["obj_id"], e["score"], np.asarray(e["pose"]), e["time"])
                for r in out if r["ok"] and "estimates" in r for e in r["estimates"]
            ]  # fmt: skip
            return PlainTextResponse(results_csv(rows), media_type="text/csv")
        return {"job": jobs.get(job_id), "frames": out}

    @app.get("/v1/jobs/{job_id}/events")
    async def job_events(job_id: str):
        """Server-sent events: ``progress`` (the job's state and frames done) whenever it changes,
        ``incumbent`` (a frame's search found a cheaper complete scene: ``{"frame", "cost", "w",
        "seconds", "objects"}``, objects as in an estimate's answer) as they come, and ``end``
        when the job is done, cancelled or failed. Each event has an ``id`` (its sequence number
        for incumbents)."""
        jobs.get(job_id)

        async def stream():
            last, seq = None, 0
            while True:
                j = await run_in_threadpool(jobs.get, job_id)
                for ev in await run_in_threadpool(jobs.events, job_id, seq):
                    seq = ev["seq"]
                    yield f"id: {seq}\nevent: {ev['kind']}\ndata: {json.dumps({'frame': ev['frame']} | ev['data'])}\n\n"
                now = (j["state"], j["frames_done"])
                if now != last:
                    last = now
                    yield f"event: progress\ndata: {json.dumps({k: j[k] for k in ('id', 'state', 'frames', 'frames_done', 'frames_failed')})}\n\n"
                if j["state"] in ("done", "cancelled", "failed"):
                    yield f"event: end\ndata: {json.dumps({'state': j['state']})}\n\n"
                    return
                await asyncio.sleep(0.5)

        return StreamingResponse(stream(), media_type="text/event-stream")

    @app.delete("/v1/jobs/{job_id}", response_model=S.JobInfo)
    def cancel(job_id: str) -> dict:
        jobs.get(job_id)
        jobs.set_state(job_id, "cancelled", only_from=("queued", "running"))
        return jobs.get(job_id)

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


class BodyLimit:
    """ASGI middleware: a request body (chunked, or with a Content-Length that lies) stops being
    read past ``limit`` bytes, and the answer is 413 naming ``body``. (A body whose declared
    Content-Length is over the limit is refused before any of it is read, in ``_guard``.)"""

    def __init__(self, app, limit: int):
        self.app, self.limit = app, int(limit)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        seen = 0

        async def limited():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > self.limit:
                    raise StarletteHTTPException(413, f"request body over {self.limit} bytes")
            return msg

        await self.app(scope, limited, send)
