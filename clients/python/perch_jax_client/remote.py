"""RemoteScorer: the Scorer interface perch_jax's estimator uses, served by a perch-jax service.

    from perch_jax_client import RemoteScorer
    res = perch_jax.estimate(observation, models, cfg, scorer=RemoteScorer("http://gpu-box:8000"))

runs the search loop here and every scoring call (rendering, cost terms, ICP) on the server, in
a session of its own there. Models are uploaded from their source files with the options they
were loaded with; the server's preprocessing must give the same content hash, or add_model
refuses (the answers would differ). Needs perch_jax installed here (the calls carry its types).
"""

from __future__ import annotations

import pathlib

from perch_jax_client import wire


class RemoteScorer:
    """A scorer session on a perch-jax server (see the module docstring)."""

    def __init__(self, base_url: str, *, api_key: str | None = None, timeout: float = 600.0):
        from perch_jax_client import Client

        self.client = Client(base_url, api_key=api_key, timeout=timeout)
        self.session = self.client._request("POST", "/v1/scorer")["session"]
        self._models: dict[str, str] = {}
        self.calls = 0

    def _rpc(self, method: str, *args, **kwargs):
        body = {"args": wire.encode(list(args)), "kwargs": wire.encode(kwargs)}
        self.calls += 1
        return wire.decode(self.client._request("POST", f"/v1/scorer/{self.session}/{method}", json=body))

    def add_model(self, model, model_id: str | None = None) -> str:
        mid = model_id or model.name
        if mid in self._models:
            return mid
        src = pathlib.Path(str(model.source))
        if not src.is_file():
            raise ValueError(f"{mid}: RemoteScorer uploads a model's source file; {model.source!r} is not one")
        info = self.client.upload_model(src, name=mid, units=model.units, symmetry=model.symmetry.spec(), render_faces=model.render_faces)
        if info.get("content_hash") not in (None, model.content_hash):
            raise ValueError(
                f"{mid}: the server preprocessed the model differently (hash {info['content_hash']} against {model.content_hash})"
            )
        self._models[mid] = self._rpc("add_model", info["id"], mid)
        return mid

    @property
    def model_ids(self) -> list[str]:
        return list(self._models)

    def close(self) -> None:
        try:
            self.client._request("DELETE", f"/v1/scorer/{self.session}")
        except Exception:  # the server may be gone; the session expires there anyway
            pass
        self.client.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _forward(name):
    def call(self, *args, **kwargs):
        return self._rpc(name, *args, **kwargs)

    call.__name__ = name
    call.__doc__ = f"perch_jax.Scorer.{name}, on the server."
    return call


for _name in wire.SCORER_METHODS:
    setattr(RemoteScorer, _name, _forward(_name))
