"""Service settings, from the environment.

``PERCH_DATA_DIR`` holds the uploaded models and the job store; every other setting is
``PERCH_JAX_<NAME>`` (``PERCH_JAX_MAX_UPLOAD_BYTES=...``).
"""

from __future__ import annotations

import pathlib

from pydantic import AliasChoices, Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PERCH_JAX_")

    data_dir: pathlib.Path = Field(
        default=pathlib.Path("perch-data"), validation_alias=AliasChoices("PERCH_DATA_DIR", "PERCH_JAX_DATA_DIR")
    )
    host: str = "127.0.0.1"
    port: int = 8000
    api_key: str | None = None  # when set, every /v1 route wants the header X-API-Key
    max_request_bytes: int = 64 << 20  # any request body
    max_upload_bytes: int = 64 << 20  # one mesh file
    max_image_pixels: int = 4096 * 4096  # a depth image
    max_scenes: int = 64  # registered frames kept (least recently used dropped first)
    max_score_batch: int = 65536  # candidates in one /v1/score request
    max_time_limit: float = 600.0  # seconds of one synchronous estimate
    max_scorer_sessions: int = 8  # remote scorers open at once (least recently used closed first)
    # estimates at once (synchronous and job frames; their scoring shares device calls). 1: on a
    # 2-core CPU, 16 estimates one at a time had 1.4-2.1x the throughput of 16 at once (BENCHMARKS.md)
    max_running: int = 1
    batch_wait: float = 0.002  # seconds a scoring call waits for other searches' calls to share a device call
    max_queued_hypotheses: int = 1 << 18  # candidates queued for the device; beyond it: 503 with Retry-After
    max_waiting: int = 16  # synchronous estimates waiting for a turn; beyond it: 429 with Retry-After
