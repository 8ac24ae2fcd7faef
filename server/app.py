"""App factory: ``uvicorn server.app:create_app --factory``.

Today the service exposes its health and versions only; scoring, estimation and job routes arrive
with the service issue (see README, "Status").
"""

from __future__ import annotations

import jax
from fastapi import FastAPI

import perch_jax
from server.settings import Settings


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or Settings()
    app = FastAPI(title="perch-jax", version=perch_jax.__version__)
    app.state.settings = settings

    @app.get("/healthz")
    def healthz() -> dict:
        dev = jax.devices()[0]
        return {"status": "ok", "version": perch_jax.__version__, "jax": jax.__version__, "device": f"{dev.platform}:{dev.device_kind}"}

    return app
