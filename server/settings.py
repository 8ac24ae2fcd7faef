"""Service settings, from the environment (PERCH_JAX_*)."""

from __future__ import annotations

from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="PERCH_JAX_")

    host: str = "127.0.0.1"
    port: int = 8000
    max_request_bytes: int = 64 << 20
