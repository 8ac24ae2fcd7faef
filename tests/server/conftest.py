"""A real uvicorn server of the service, as a subprocess on a free loopback port."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

httpx = pytest.importorskip("httpx")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(data_dir, port: int | None = None, **env) -> tuple[subprocess.Popen, str]:
    """(process, base url) of ``uvicorn server.app:create_app --factory`` with PERCH_DATA_DIR =
    ``data_dir`` and the extra environment ``env``, once it answers /healthz."""
    port = port or free_port()
    e = dict(os.environ, PERCH_DATA_DIR=str(data_dir), **{k: str(v) for k, v in env.items()})
    proc = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "server.app:create_app", "--factory", "--host", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=e,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            httpx.get(url + "/healthz", timeout=1)
            return proc, url
        except httpx.HTTPError:
            if proc.poll() is not None:
                raise RuntimeError(proc.stdout.read().decode()) from None
            time.sleep(0.1)
    proc.kill()
    raise RuntimeError("the server did not answer within 60 s")


@pytest.fixture(scope="session")
def synth_bench(tmp_path_factory):
    """Two small synthetic frames (320x240, two demo objects each, perch-jax synth's generator) in
    BOP layout: the service tests are about the service, not the estimates."""
    from perch_jax.data.synth import SynthConfig, generate

    root = tmp_path_factory.mktemp("synth-bench") / "bench"
    cfg = SynthConfig(scenes=2, objects=(2, 2), clutter=(0, 0), models="demo", seed=5, wall_probability=0.0, width=320, height=240)
    generate(root, cfg)
    return root


def stop_server(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
