"""Python SDK for the perch-jax service: health, models, frames, scoring and estimation.

    from perch_jax_client import Client
    with Client("http://127.0.0.1:8000") as c:
        model = c.upload_model("can.ply", units="mm", symmetry="continuous")
        res = c.estimate(depth_png=open("000000.png", "rb").read(), depth_scale=1.0,
                         intrinsics=dict(fx=572.4, fy=573.6, cx=325.3, cy=242.0, width=640, height=480),
                         objects=[model["id"]], config={"time_limit": 30})

``AsyncClient`` has the same methods as coroutines (``await c.estimate(...)``; ``job_events``
is an async iterator). Answers are dicts typed in :mod:`perch_jax_client.types`. Errors come
back as :class:`ServiceError` with the HTTP status, the field the server named and its message;
429 and 503 are retried with exponential backoff (honouring Retry-After). ``RemoteScorer``
(perch_jax_client.remote) runs a search here with its scoring on the server.
"""

from __future__ import annotations

import base64
import io
import pathlib
import time

import httpx

from perch_jax_client import types as T

__version__ = "0.1.0"


class ServiceError(Exception):
    """A 4xx or 5xx answer: ``status``, ``field`` (the input the server named, if any), ``message``."""

    def __init__(self, status: int, field: str | None, message: str):
        self.status, self.field, self.message = status, field, message
        super().__init__(f"{status}: {field + ': ' if field else ''}{message}")


def array(a) -> dict:
    """A numpy array in the service's wire form (base64 .npy)."""
    import numpy as np

    b = io.BytesIO()
    np.save(b, np.ascontiguousarray(a))
    return {"format": "npy", "data": base64.b64encode(b.getvalue()).decode()}


def from_array(payload: dict):
    """A numpy array from the service's wire form."""
    import numpy as np

    raw = base64.b64decode(payload["data"])
    if payload.get("format") == "npy":
        return np.load(io.BytesIO(raw), allow_pickle=False)
    from perch_jax_client.wire import DTYPES

    dt = DTYPES[payload["dtype"]]
    return np.frombuffer(raw, dt).reshape(payload["shape"])


def _error(r: httpx.Response) -> ServiceError:
    try:
        body = r.json()
        field, msg = body.get("field"), body.get("message", r.text)
    except ValueError:
        field, msg = None, r.text
    return ServiceError(r.status_code, field, msg)


def _retry_after(r: httpx.Response, attempt: int, backoff: float) -> float:
    wait = r.headers.get("retry-after")
    return float(wait) if wait and wait.replace(".", "", 1).isdigit() else backoff * 2**attempt


def _json(r: httpx.Response):
    return r.json() if r.content and r.headers.get("content-type", "").startswith("application/json") else None


def _decode_score(r: dict) -> dict:
    r["counts"] = {k: from_array(v) for k, v in r["counts"].items()}
    r["cost"] = from_array(r["cost"])
    if r.get("residual") is not None:
        r["residual"] = from_array(r["residual"])
    return r


class _SSE:
    """Server-sent event lines in, (event, data dict) pairs out: ``feed(line)`` returns the pair a
    ``data:`` line completes, else None."""

    def __init__(self):
        self.event = None

    def feed(self, line: str):
        import json

        if line.startswith("event:"):
            self.event = line[6:].strip()
        elif line.startswith("data:"):
            return self.event, json.loads(line[5:])
        return None


class _API:
    """The routes, each built once: ``self._request(method, url, then=f, **httpx kwargs)`` is
    the answer (Client) or a coroutine of it (AsyncClient), ``then`` applied to the JSON."""

    def health(self) -> T.Health:
        return self._request("GET", "/v1/health")

    # -- models
    def upload_model(
        self, path, *, name: str | None = None, units: str = "auto", symmetry: str | None = None, render_faces: int | None = 1000
    ) -> T.ModelInfo:
        """Upload a mesh file; ``render_faces`` None renders the mesh as it is (no decimation)."""
        p = pathlib.Path(path)
        data = (
            {"units": units, "render_faces": "none" if render_faces is None else str(render_faces)}
            | ({"name": name} if name else {})
            | ({"symmetry": symmetry} if symmetry else {})
        )
        return self._request("POST", "/v1/models", files={"file": (p.name, p.read_bytes())}, data=data)

    def models(self) -> list[T.ModelInfo]:
        return self._request("GET", "/v1/models")

    def model(self, model_id: str) -> T.ModelInfo:
        return self._request("GET", f"/v1/models/{model_id}")

    def delete_model(self, model_id: str) -> None:
        return self._request("DELETE", f"/v1/models/{model_id}")

    # -- frames, scoring, estimation
    @staticmethod
    def frame(
        intrinsics: dict,
        *,
        depth=None,
        depth_png: bytes | None = None,
        depth_scale: float = 1.0,
        mask=None,
        up=None,
        camera_from_table=None,
    ) -> dict:
        """A frame body: ``depth`` ((H, W) metres, numpy) or ``depth_png`` (bytes of a 16-bit PNG)."""
        f = {"intrinsics": dict(intrinsics)}
        if depth_png is not None:
            f |= {"depth_png": base64.b64encode(depth_png).decode(), "depth_scale": depth_scale}
        if depth is not None:
            f["depth"] = array(depth)
        if mask is not None:
            f["mask"] = array(mask)
        if up is not None:
            f["up"] = [float(x) for x in up]
        if camera_from_table is not None:
            f["camera_from_table"] = [[float(x) for x in row] for row in camera_from_table]
        return f

    def add_scene(self, intrinsics: dict, **frame) -> T.SceneInfo:
        return self._request("POST", "/v1/scenes", json=self.frame(intrinsics, **frame))

    def score(self, scene_id: str, model_ids, poses, parent=(), **options) -> T.ScoreResult:
        """Cost terms of candidates (B, 4, 4) added to ``parent`` ((model_id, 4x4 pose) pairs);
        counts and costs come back as numpy arrays."""
        import numpy as np

        ids = [model_ids] if isinstance(model_ids, str) else list(model_ids)
        par = [{"model_id": m, "pose": [float(x) for x in np.asarray(p).reshape(-1)]} for m, p in parent]
        body = {"scene_id": scene_id, "model_ids": ids, "poses": array(poses), "parent": par} | options
        return self._request("POST", "/v1/score", json=body, then=_decode_score)

    def estimate(
        self,
        objects,
        *,
        scene_id: str | None = None,
        frame: dict | None = None,
        intrinsics: dict | None = None,
        config: dict | None = None,
        **frame_kw,
    ) -> T.EstimateResult:
        """Poses of ``objects`` (model ids; repeat one for replicates) in a registered scene, a
        frame body (:meth:`frame`), or a frame given here by :meth:`frame`'s arguments;
        ``config``: fields of perch_jax.EstimatorConfig."""
        body = {"objects": list(objects), "config": config or {}}
        if scene_id is not None:
            body["scene_id"] = scene_id
        else:
            body["frame"] = frame if frame is not None else self.frame(intrinsics, **frame_kw)
        return self._request("POST", "/v1/estimate", json=body)

    # -- jobs
    def submit_job(
        self, *, bop: str | None = None, frames: list | None = None, scene_ids=None, obj_ids=None, config: dict | None = None
    ) -> T.JobInfo:
        """A durable job: every image of a BOP folder under the server's data dir (``bop``), or
        ``frames`` ({frame: :meth:`frame`, objects: model ids, scene_id, im_id, obj_ids})."""
        body = {"config": config or {}}
        if bop is not None:
            body |= {"bop": bop, "scene_ids": scene_ids, "obj_ids": obj_ids}
        if frames is not None:
            body["frames"] = frames
        return self._request("POST", "/v1/jobs", json=body)

    def job(self, job_id: str) -> T.JobInfo:
        return self._request("GET", f"/v1/jobs/{job_id}")

    def jobs(self, state: str | None = None) -> list[T.JobInfo]:
        return self._request("GET", "/v1/jobs", params={"state": state} if state else None)

    def cancel_job(self, job_id: str) -> T.JobInfo:
        return self._request("DELETE", f"/v1/jobs/{job_id}")

    def job_results(self, job_id: str) -> T.JobResults:
        """{job, frames: [per frame: frame, ok, seconds, scene_id, im_id, status, cost, estimates]}."""
        return self._request("GET", f"/v1/jobs/{job_id}/result")

    def job_results_csv(self, job_id: str) -> str:
        """The job's estimates as a BOP results CSV."""
        return self._request("GET", f"/v1/jobs/{job_id}/result", headers={"Accept": "text/csv"}, text=True)


def _headers(api_key: str | None) -> dict:
    return {"X-API-Key": api_key} if api_key else {}


def _answer(r: httpx.Response, attempt: int, client, then, text: bool):
    """(seconds to wait before retrying a 429 / 503, None) or (None, the answer); ServiceError
    for any other 4xx / 5xx."""
    if r.status_code in (429, 503) and attempt < client.retries:
        return _retry_after(r, attempt, client.backoff), None
    if r.status_code >= 400:
        raise _error(r)
    out = r.text if text else _json(r)
    return None, (then(out) if then else out)


class _Wait:
    """wait_job's bookkeeping, for both clients: ``done(info)`` reports a change to ``progress``,
    says whether the job has ended, and raises TimeoutError after ``timeout`` seconds."""

    def __init__(self, job_id: str, timeout: float | None, progress):
        self.job_id, self.timeout, self.progress = job_id, timeout, progress
        self.t0, self.last = time.monotonic(), None

    def done(self, j: dict | None) -> bool:
        if j is not None and self.progress and (j["state"], j["frames_done"]) != self.last:
            self.progress(j)
            self.last = (j["state"], j["frames_done"])
        if j is not None and j["state"] in ("done", "cancelled", "failed"):
            return True
        if self.timeout is not None and time.monotonic() - self.t0 > self.timeout:
            raise TimeoutError(f"job {self.job_id} not finished after {self.timeout} s")
        return False


class Client(_API):
    """A client of one perch-jax server (synchronous)."""

    def __init__(self, base_url: str, *, api_key: str | None = None, timeout: float = 600.0, retries: int = 5, backoff: float = 0.5):
        self._http = httpx.Client(base_url=base_url, timeout=timeout, headers=_headers(api_key))
        self.retries, self.backoff = retries, backoff

    def _request(self, method: str, url: str, then=None, text: bool = False, **kw):
        for attempt in range(self.retries + 1):
            wait, out = _answer(self._http.request(method, url, **kw), attempt, self, then, text)
            if wait is None:
                return out
            time.sleep(wait)
        raise AssertionError("unreachable")

    def job_events(self, job_id: str):
        """The job's server-sent events as (event, data dict), until it ends: ``progress``,
        ``incumbent`` (a frame's search found a cheaper scene) and ``end``."""
        with self._http.stream("GET", f"/v1/jobs/{job_id}/events", timeout=None) as r:
            if r.status_code >= 400:
                r.read()
                raise _error(r)
            sse = _SSE()
            for line in r.iter_lines():
                ev = sse.feed(line)
                if ev is not None:
                    yield ev

    def wait_job(self, job_id: str, *, timeout: float | None = None, progress=None, poll: float = 1.0) -> T.JobInfo:
        """Poll until the job is done, cancelled or failed (``progress(info)`` at each change);
        the last info. TimeoutError after ``timeout`` seconds. Survives the server's restarts."""
        w = _Wait(job_id, timeout, progress)
        while True:
            try:
                j = self.job(job_id)
            except httpx.TransportError:  # the server restarting: try again
                j = None
            if w.done(j):
                return j
            time.sleep(poll)

    def close(self) -> None:
        self._http.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class AsyncClient(_API):
    """A client of one perch-jax server for asyncio: :class:`Client`'s methods as coroutines.

    async with AsyncClient(url) as c:
        results = await asyncio.gather(*(c.estimate([mid], frame=f) for f in frames))
    """

    def __init__(self, base_url: str, *, api_key: str | None = None, timeout: float = 600.0, retries: int = 5, backoff: float = 0.5):
        self._http = httpx.AsyncClient(base_url=base_url, timeout=timeout, headers=_headers(api_key))
        self.retries, self.backoff = retries, backoff

    async def _request(self, method: str, url: str, then=None, text: bool = False, **kw):
        import asyncio

        for attempt in range(self.retries + 1):
            wait, out = _answer(await self._http.request(method, url, **kw), attempt, self, then, text)
            if wait is None:
                return out
            await asyncio.sleep(wait)
        raise AssertionError("unreachable")

    async def job_events(self, job_id: str):
        """The job's server-sent events as (event, data dict), until it ends (an async iterator)."""
        async with self._http.stream("GET", f"/v1/jobs/{job_id}/events", timeout=None) as r:
            if r.status_code >= 400:
                await r.aread()
                raise _error(r)
            sse = _SSE()
            async for line in r.aiter_lines():
                ev = sse.feed(line)
                if ev is not None:
                    yield ev

    async def wait_job(self, job_id: str, *, timeout: float | None = None, progress=None, poll: float = 1.0) -> T.JobInfo:
        """As :meth:`Client.wait_job`."""
        import asyncio

        w = _Wait(job_id, timeout, progress)
        while True:
            try:
                j = await self.job(job_id)
            except httpx.TransportError:
                j = None
            if w.done(j):
                return j
            await asyncio.sleep(poll)

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self):
        return self

    async def __aexit__(self, *exc):
        await self.aclose()


def __getattr__(name):  # RemoteScorer needs perch_jax: imported on first use
    if name == "RemoteScorer":
        from perch_jax_client.remote import RemoteScorer

        return RemoteScorer
    raise AttributeError(f"module 'perch_jax_client' has no attribute {name!r}")
