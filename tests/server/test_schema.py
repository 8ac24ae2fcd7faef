"""Schemathesis against a real uvicorn: requests generated from the service's own OpenAPI schema
(bodies, paths and parameters that fit it, and many that do not) never get a 5xx."""

from __future__ import annotations

import pytest

schemathesis = pytest.importorskip("schemathesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from schemathesis.checks import not_a_server_error  # noqa: E402

from tests.server.conftest import start_server, stop_server  # noqa: E402

EXAMPLES = 25  # per operation


def test_no_request_gets_a_server_error(tmp_path):
    proc, url = start_server(tmp_path / "perch-data", PERCH_JAX_MAX_REQUEST_BYTES=1 << 20)
    try:
        schema = schemathesis.openapi.from_url(url + "/openapi.json")
        ops = [r.ok() for r in schema.get_all_operations()]
        assert len(ops) >= 15
        tried = []
        for op in ops:

            @given(case=op.as_strategy())
            @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck), database=None)
            def run(case):
                case.call_and_validate(checks=[not_a_server_error], timeout=60)

            run()
            tried.append(f"{op.method.upper()} {op.path}")
        assert "POST /v1/models" in tried and "POST /v1/estimate" in tried
    finally:
        stop_server(proc)
