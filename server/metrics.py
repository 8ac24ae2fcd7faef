"""Prometheus metrics of one service process (``GET /metrics``), on a registry of its own."""

from __future__ import annotations

import threading

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram


class Metrics:
    def __init__(self):
        self.registry = CollectorRegistry()
        self.requests = Counter("perch_requests_total", "HTTP requests", ["route", "status"], registry=self.registry)
        self.latency = Histogram(
            "perch_request_seconds", "HTTP request latency", ["route"], registry=self.registry,
            buckets=(0.005, 0.02, 0.1, 0.5, 1, 2, 5, 10, 30, 60, 120, 300, 600),
        )  # fmt: skip
        self.call = Histogram(
            "perch_scorer_call_hypotheses", "hypotheses per scoring call of one search (estimates, jobs, remote scorers, /v1/score)",
            registry=self.registry, buckets=(1, 8, 64, 256, 512, 1024, 2048, 4096, 16384, 65536),
        )  # fmt: skip
        self.device_call = Histogram(
            "perch_scorer_device_batch_hypotheses", "hypotheses per device call of the cost kernel (calls of searches coalesced)",
            registry=self.registry, buckets=(1, 8, 64, 256, 512, 1024, 2048, 4096, 16384, 65536),
        )  # fmt: skip
        self.device_calls = Counter(
            "perch_scorer_device_calls_total", "device calls of the cost kernel, by how many searches' calls they served",
            ["shared"], registry=self.registry,
        )  # fmt: skip
        self.largest = Gauge(
            "perch_scorer_largest_hypotheses", "the largest scoring call of one search (call) and device call (device) so far",
            ["kind"], registry=self.registry,
        )  # fmt: skip
        self._largest = {"call": 0, "device": 0}
        self._lock = threading.Lock()
        self.jobs = Gauge("perch_jobs", "jobs by state", ["state"], registry=self.registry)
        self.queue = Gauge("perch_queue_depth", "estimates waiting or running", registry=self.registry)

    def scoring_call(self, n: int) -> None:
        """A search's scoring call of n hypotheses (scoring.device.Device's on_request)."""
        self.call.observe(n)
        self._bigger("call", n)

    def device_batch(self, n: int, chunks: int, searches: int) -> None:
        """A device call of the cost kernel over n hypotheses of ``searches`` searches' calls (on_call)."""
        self.device_call.observe(n)
        self.device_calls.labels("yes" if searches > 1 else "no").inc()
        self._bigger("device", n)

    def _bigger(self, kind: str, n: int) -> None:
        with self._lock:
            if n > self._largest[kind]:
                self._largest[kind] = n
                self.largest.labels(kind).set(n)
