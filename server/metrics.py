"""Prometheus metrics of one service process (``GET /metrics``), on a registry of its own."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram


class Metrics:
    def __init__(self):
        self.registry = CollectorRegistry()
        self.requests = Counter("perch_requests_total", "HTTP requests", ["route", "status"], registry=self.registry)
        self.latency = Histogram(
            "perch_request_seconds", "HTTP request latency", ["route"], registry=self.registry,
            buckets=(0.005, 0.02, 0.1, 0.5, 1, 2, 5, 10, 30, 60, 120, 300, 600),
        )  # fmt: skip
        self.batch = Histogram(
            "perch_scorer_batch_hypotheses", "hypotheses per scorer call", registry=self.registry,
            buckets=(1, 8, 64, 256, 1024, 4096, 16384, 65536),
        )  # fmt: skip
        self.jobs = Gauge("perch_jobs", "jobs by state", ["state"], registry=self.registry)
        self.queue = Gauge("perch_queue_depth", "estimates waiting or running", registry=self.registry)
