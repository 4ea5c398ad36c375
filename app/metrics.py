"""Prometheus metrics of the service, on a registry of its own.

One registry per app (not the process-global default) so that several apps in one test process
do not collide. Latency is broken down per stage, KServe-style: validate (parse and check the
request), queue_wait (until a worker takes the tracks), inference (features + both networks +
kinematics) and serialise (JSON encoding).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    ProcessCollector,
    generate_latest,
)
from starlette.types import ASGIApp, Message, Receive, Scope, Send

LATENCY_BUCKETS_S = (0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
STAGES = ("validate", "queue_wait", "inference", "serialise")


class Metrics:
    """Every metric the service exports; `render()` is the /metrics body."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.requests = Counter(
            "trajpred_http_requests",
            "HTTP requests by route template, method and status.",
            ["route", "method", "status"],
            registry=r,
        )
        self.request_seconds = Histogram(
            "trajpred_http_request_duration_seconds",
            "HTTP request latency by route template, s.",
            ["route"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.stage_seconds = Histogram(
            "trajpred_stage_duration_seconds",
            "Latency per stage, s: validate, queue_wait, inference (features + networks), serialise.",
            ["stage"],
            buckets=LATENCY_BUCKETS_S,
            registry=r,
        )
        self.batch_tracks = Histogram(
            "trajpred_batch_tracks",
            "Tracks per inference call (after micro-batching).",
            buckets=BATCH_BUCKETS,
            registry=r,
        )
        self.queue_tracks = Gauge("trajpred_queue_tracks", "Tracks waiting for an inference worker.", registry=r)
        self.open_streams = Gauge("trajpred_open_streams", "Open WebSocket streams.", registry=r)
        self.stream_tracks = Gauge("trajpred_stream_tracks", "Tracks followed by all open streams.", registry=r)
        self.stream_messages = Counter(
            "trajpred_stream_messages",
            "WebSocket frames answered, by outcome (ok or error code).",
            ["outcome"],
            registry=r,
        )
        self.model_ready = Gauge(
            "trajpred_model_ready", "1 once a model is loaded and matches the contract.", registry=r
        )
        self.model_info = Gauge("trajpred_model_info", "The served model (value 1).", ["name", "version"], registry=r)
        ProcessCollector(registry=r)  # CPU seconds, memory, open fds of this process
        for stage in STAGES:  # export every stage from the start, even before its first sample
            self.stage_seconds.labels(stage)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Times the enclosed block as one observation of stage `name`."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.stage_seconds.labels(name).observe(time.perf_counter() - start)

    def render(self) -> tuple[bytes, str]:
        """(body, content type) of the Prometheus text exposition."""
        return generate_latest(self.registry), CONTENT_TYPE_LATEST


class MetricsMiddleware:
    """Counts and times every HTTP request by its route template (not its raw path, whose
    cardinality a client controls). Pure ASGI: no per-request task or body buffering."""

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500  # what the client sees if the app raises before answering

        async def send_and_record(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_record)
        finally:
            # The router writes the matched route into the (shared) scope.
            route = getattr(scope.get("route"), "path", None) or "unmatched"
            self.metrics.requests.labels(route, scope["method"], str(status)).inc()
            self.metrics.request_seconds.labels(route).observe(time.perf_counter() - start)
