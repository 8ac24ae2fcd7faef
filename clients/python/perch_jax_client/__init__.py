"""Python SDK for the perch-jax service (health today; the scoring and job API follows the service)."""

from __future__ import annotations

import httpx

__version__ = "0.1.0"


class Client:
    """A client of one perch-jax server."""

    def __init__(self, base_url: str, timeout: float = 30.0):
        self._http = httpx.Client(base_url=base_url, timeout=timeout)

    def health(self) -> dict:
        r = self._http.get("/healthz")
        r.raise_for_status()
        return r.json()

    def close(self) -> None:
        self._http.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
