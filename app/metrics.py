"""Prometheus metrics of the service, on a registry of its own.

One registry per app (not the process-global default) so that several apps in one test process
do not collide. Latency is broken down per stage, KServe-style: validate (parse and check the
request), queue_wait (until a worker takes the tracks), inference (features + both networks +
kinematics) and serialise (JSON encoding).

With several server processes (app/processes.py) the metrics use prometheus_client's
multiprocess mode: each process writes its values to memory-mapped files of its own in one
directory, and whichever process answers /metrics merges every process's files. So counters and
histograms add up over the processes whatever process a scrape reaches, and a dead process's
counts stay counted. The other way, one registry per process merged behind one /metrics, would
need each scrape to ask every other process over some channel of our own, and would lose a dead
process's counts. The gauges say how they merge (`multiprocess_mode`, ignored by a single
process): the queue and the streams add up over the live processes, the model is ready if it is
in each of them. The `process_*` metrics then cover all the service's processes, the supervisor
included: CPU, memory and file descriptors summed (`ServiceProcessesCollector`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    ProcessCollector,
    generate_latest,
)
from prometheus_client.core import Metric
from prometheus_client.multiprocess import MultiProcessCollector
from starlette.types import ASGIApp, Message, Receive, Scope, Send

LATENCY_BUCKETS_S = (0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
BATCH_BUCKETS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024)
STAGES = ("validate", "queue_wait", "inference", "serialise")


class Metrics:
    """Every metric the service exports; `render()` is the /metrics body.

    multiprocess_dir: the directory of prometheus_client's multiprocess mode, already enabled
    (app/processes.py), when this process is one of several; None for a process serving alone."""

    def __init__(self, multiprocess_dir: Path | None = None, processes: int = 1) -> None:
        if multiprocess_dir is not None:
            from prometheus_client import values

            if not getattr(values.ValueClass, "_multiprocess", False):
                raise RuntimeError("multiprocess metrics asked for but not enabled (app.processes)")
        self.multiprocess_dir = multiprocess_dir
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
        self.queue_tracks = Gauge(
            "trajpred_queue_tracks", "Tracks waiting for an inference worker.", registry=r, multiprocess_mode="livesum"
        )
        self.open_streams = Gauge(
            "trajpred_open_streams", "Open WebSocket streams.", registry=r, multiprocess_mode="livesum"
        )
        self.stream_tracks = Gauge(
            "trajpred_stream_tracks", "Tracks followed by all open streams.", registry=r, multiprocess_mode="livesum"
        )
        self.stream_messages = Counter(
            "trajpred_stream_messages",
            "WebSocket frames answered, by outcome (ok or error code).",
            ["outcome"],
            registry=r,
        )
        self.model_ready = Gauge(
            "trajpred_model_ready",
            "1 once a model is loaded and matches the contract (in every server process).",
            registry=r,
            multiprocess_mode="livemin",
        )
        self.model_info = Gauge(
            "trajpred_model_info",
            "The served model (value 1).",
            ["name", "version"],
            registry=r,
            multiprocess_mode="livemax",
        )
        self.processes = Gauge(
            "trajpred_processes",
            "Server processes sharing the port (TRAJPRED_PROCESSES).",
            registry=r,
            multiprocess_mode="livemax",
        )
        self.processes.set(processes)
        if multiprocess_dir is None:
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
        """(body, content type) of the Prometheus text exposition: this process's registry, or
        with several processes every process's values merged."""
        if self.multiprocess_dir is None:
            return generate_latest(self.registry), CONTENT_TYPE_LATEST
        merged = CollectorRegistry()
        MultiProcessCollector(merged, path=str(self.multiprocess_dir))
        merged.register(ServiceProcessesCollector())
        return generate_latest(merged), CONTENT_TYPE_LATEST


class ServiceProcessesCollector:
    """The standard process_* metrics summed over the supervisor and its server processes (read
    from /proc by prometheus_client's ProcessCollector, one pid at a time): CPU seconds, resident
    and virtual memory, open file descriptors; the start time is the supervisor's. Resident
    memory summed counts the pages the processes share once per process: an upper bound."""

    SUMMED = ("process_cpu_seconds_total", "process_resident_memory_bytes", "process_virtual_memory_bytes")

    def collect(self) -> Iterator[Metric]:
        supervisor = os.getppid()
        pids = [supervisor, *_children(supervisor)]
        totals: dict[str, float] = {}
        kinds: dict[str, tuple[str, str]] = {}
        for pid in pids:
            for family in ProcessCollector(pid=lambda pid=pid: pid, registry=None).collect():
                for sample in family.samples:
                    kinds.setdefault(sample.name, (family.type, family.documentation))
                    if sample.name in (*self.SUMMED, "process_open_fds"):
                        totals[sample.name] = totals.get(sample.name, 0.0) + sample.value
                    elif pid == supervisor:  # start time, max fds: the service's first process
                        totals[sample.name] = sample.value
        for name, value in totals.items():
            kind, doc = kinds[name]
            family = Metric(name.removesuffix("_total") if kind == "counter" else name, doc, kind)
            family.add_sample(name, {}, value)
            yield family


def _children(pid: int) -> list[int]:
    """The pids of pid's children (Linux: /proc/PID/task/PID/children)."""
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except (OSError, ValueError):
        return []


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
