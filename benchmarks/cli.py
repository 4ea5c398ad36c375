"""`trajpred bench`: the service and the naive baseline, one after the other, on 2 pinned cores.

Each server is started alone (taskset -c 0,1), driven over loopback by the load generator in
processes of its own (benchmarks/load.py), through every scenario; then its peak RSS is read and
it is stopped. The table puts both side by side with service / baseline ratios, checks the goals
set for the service (benchmarks/goals.py), and is written to benchmarks/RESULTS.md with the command
and the machine at its top.
A benchmark, not a test: nothing here fails on a time.

The service runs as `trajpred serve` would on the pinned cores: with its default of one server
process per core it may use (`--processes N` to choose). The scenarios are written for the 2-core
target (two processes); on more, the ones marked `scales` get proportionally more clients or
connections, so that every process has as much to do. Both servers get the same load.

    trajpred bench                        # shipped model, 10 s per scenario: about 4 minutes
    trajpred bench --quick --model-dir D  # a smoke run of a few seconds per scenario
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from benchmarks.goals import (
    BASELINE_THROUGHPUT,
    BATCHED_THROUGHPUT,
    CONCURRENT_P99,
    CONCURRENT_THROUGHPUT,
    MANY_STREAMS_P99,
    MEMORY,
    REST_SHARE,
    SINGLE_P50,
    SINGLE_P99,
    STREAM_BESIDE_REST_P99,
    STREAM_LOST,
    STREAM_P99,
    WORLD_P50,
    all_met,
)

if TYPE_CHECKING:  # the heavy imports happen in run(); the types only for annotations
    from app.core.manifest import Manifest

DEFAULT_OUT = Path("benchmarks") / "RESULTS.md"


REFERENCE_PROCESSES = 2
"""The server processes the scenarios' counts are written for: one per core of the 2-core target."""


@dataclass(frozen=True)
class Scenario:
    key: str
    template: str  # the title, with {concurrency}, {tracks} and {rest_clients} filled in
    kind: str  # http | stream | mixed (streams and REST clients at once)
    concurrency: int = 1  # http: closed-loop clients; stream, mixed: connections
    tracks: int = 1  # http: tracks per request; stream, mixed: tracks per connection
    ws_compression: str = "deflate"  # stream: what the client offers
    world: bool = False  # http: histories in world coordinates on a curve, with the request's road
    rest_clients: int = 0  # mixed: closed-loop single-track REST clients beside the streams
    scales: bool = False  # more clients / connections beyond REFERENCE_PROCESSES server processes
    compact: bool = False  # stream: /v1/stream?compact=true (the service only: the baseline has no such answer)

    @property
    def service_only(self) -> bool:
        """Measured on the service alone: the naive baseline has nothing to compare (roads, compact answers)."""
        return self.world or self.compact

    @property
    def title(self) -> str:
        return self.template.format(concurrency=self.concurrency, tracks=self.tracks, rest_clients=self.rest_clients)

    def scaled(self, processes: int) -> Scenario:
        """This scenario for a server of `processes` processes: as written up to
        REFERENCE_PROCESSES, proportionally more clients and connections beyond (if it scales)."""
        if not self.scales or processes <= REFERENCE_PROCESSES:
            return self
        factor = processes / REFERENCE_PROCESSES
        return replace(
            self, concurrency=math.ceil(self.concurrency * factor), rest_clients=math.ceil(self.rest_clients * factor)
        )


SCENARIOS = (
    Scenario("single", "single-track POST /v1/predict, 1 client", "http", 1, 1),
    # The same, in world coordinates: the conversion's cost beside the road-aligned p50, measured in
    # the same run (the service only: the naive baseline knows no roads).
    Scenario("single_world", "single-track POST /v1/predict in world coordinates, 1 client", "http", 1, 1, world=True),
    Scenario("c32", "single-track POST /v1/predict, {concurrency} concurrent clients", "http", 32, 1, scales=True),
    Scenario(
        "batch64", "{tracks}-track POST /v1/predict, {concurrency} concurrent clients", "http", 4, 64, scales=True
    ),
    # Clients offer permessage-deflate as websockets and browsers do by default. The service
    # declines it (app/cli_serve.py: compressing a 200-track answer would hold the event loop for
    # most of a 10 Hz frame; docs/PERFORMANCE.md, "The numbers behind the defaults"); the naive
    # baseline, on uvicorn's defaults as a first version would be, accepts it. One sensor of 200
    # tracks is one connection whatever the processes: it does not scale.
    Scenario("ws200", "WS /v1/stream, 1 connection x 200 tracks at 10 Hz", "stream", 1, 200),
    # The same with compact answers (each number once): what rendering, sending and parsing cost.
    Scenario(
        "ws200_compact",
        "WS /v1/stream?compact=true, 1 connection x 200 tracks at 10 Hz",
        "stream",
        1,
        200,
        compact=True,
    ),
    Scenario(
        "ws10x20",
        "WS /v1/stream, {concurrency} connections x {tracks} tracks at 10 Hz",
        "stream",
        10,
        20,
        scales=True,
    ),
    # A host serving sensors and queries at once: the ws10x20 streams while closed-loop clients
    # send single-track requests; each side's latency is measured over the same window.
    Scenario(
        "mixed",
        "WS /v1/stream, {concurrency} connections x {tracks} tracks at 10 Hz, with {rest_clients} single-track "
        "REST clients",
        "mixed",
        10,
        20,
        rest_clients=8,
        scales=True,
    ),
    # One sensor of 200 tracks while 16 clients send single tracks: streams must come first.
    Scenario(
        "mixed200",
        "WS /v1/stream, {concurrency} connection x {tracks} tracks at 10 Hz, with {rest_clients} single-track "
        "REST clients",
        "mixed",
        1,
        200,
        rest_clients=16,
    ),
)
STREAM_RATE_HZ = 10.0
STREAM_GRACE_S = 1.0
"""A frame not answered within this long after the last frame was due counts as dropped."""
MIXED_FILL_S = 2.0
"""Mixed scenario: the REST side's extra warm-up, about the time the streams take to fill their
windows before their first measured frame, so that both sides measure the same window."""


def configure(parser: argparse.ArgumentParser) -> None:
    """Options only: the heavy imports happen in run()."""
    parser.add_argument(
        "--model-dir",
        type=Path,
        default=None,
        help="model directory (default: the one `trajpred serve` would serve, the shipped model)",
    )
    parser.add_argument("--duration-s", type=float, default=10.0, help="measured seconds per scenario (default 10)")
    parser.add_argument("--warmup-s", type=float, default=1.0, help="unmeasured seconds before each (default 1)")
    parser.add_argument("--quick", action="store_true", help="a smoke run: 1 s per scenario, 0.3 s warm-up")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"results file (default {DEFAULT_OUT})")
    parser.add_argument(
        "--client",
        choices=("auto", "wrk", "python"),
        default="auto",
        help="REST load generator: wrk if installed (auto), or the httpx asyncio client",
    )
    parser.add_argument("--log-dir", type=Path, default=None, help="server logs (default: a temporary directory)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the generated tracks")
    parser.add_argument(
        "--processes",
        type=int,
        default=None,
        help="the service's server processes (default: its own, one per core of the pinned ones)",
    )


@dataclass
class ServerRun:
    """What one server did through every scenario."""

    name: str
    results: dict[str, dict[str, Any]] = field(default_factory=dict)
    cpu: dict[str, dict[str, float]] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    peak_rss_bytes: int | None = None  # VmHWM summed over the server's processes
    peak_pss_bytes: int | None = None  # the largest PSS sum sampled (after each scenario)
    ready_s: float | None = None
    allowed_cpus: str | None = None
    processes: int = 1  # server processes serving the port
    scale: int = REFERENCE_PROCESSES  # the process count the scenarios were scaled for

    def scenarios(self) -> tuple[Scenario, ...]:
        return tuple(s.scaled(self.scale) for s in SCENARIOS)


def run(args: argparse.Namespace) -> int:
    import tempfile

    from app.core.manifest import ManifestError, load_manifest
    from app.settings import ModelStoreError, Settings
    from benchmarks import load

    if args.quick:
        args.duration_s, args.warmup_s = 1.0, 0.3
    try:
        model_dir = args.model_dir if args.model_dir is not None else Settings().resolve_model_dir()
        manifest = load_manifest(model_dir)
    except (ManifestError, ModelStoreError) as exc:
        hint = "" if args.model_dir is not None else " (the shipped model is not there yet: pass --model-dir)"
        print(f"trajpred bench: {exc}{hint}", file=sys.stderr)
        return 2
    client = args.client
    if client == "auto":
        client = "wrk" if load.wrk_available() else "python"
    elif client == "wrk" and not load.wrk_available():
        print("trajpred bench: --client wrk but wrk is not installed (apt-get install wrk)", file=sys.stderr)
        return 2

    with tempfile.TemporaryDirectory(prefix="trajpred-bench-") as tmp:
        log_dir = args.log_dir if args.log_dir is not None else Path(tmp)
        context = describe_machine(client)
        service = bench_server("service", model_dir, manifest, client, args, log_dir, scale=None)
        # The baseline gets the service's load: the same clients and connections.
        baseline = bench_server("baseline", model_dir, manifest, client, args, log_dir, scale=service.scale)
        runs = [service, baseline]
        context["load_after"] = _loadavg()
    report = render_report(command_line(), context, manifest, model_dir, runs, args, client)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(report)
    print(report)
    print(f"written to {args.out}")
    return 0


def command_line() -> str:
    """How this run was started, as `trajpred bench ...`."""
    argv = sys.argv[1:]
    if "bench" in argv:
        argv = argv[argv.index("bench") + 1 :]
    return shlex.join(["trajpred", "bench", *argv])


def bench_server(
    name: str,
    model_dir: Path,
    manifest: Manifest,
    client: str,
    args: argparse.Namespace,
    log_dir: Path,
    scale: int | None,
) -> ServerRun:
    """Starts one server, runs every scenario against it (scaled for `scale` processes, None: its
    own process count), measures its memory, stops it."""
    import resource
    import time

    from benchmarks import server

    port = server.free_port()
    if name == "service":
        command = server.service_command(model_dir, port, getattr(args, "processes", None))
    else:
        command = server.baseline_command(model_dir, port)
    process = server.ServerProcess(name, command, port, log_dir / f"{name}.log", server.usable_cores())
    out = ServerRun(name)
    print(f"[{name}] starting: {shlex.join(command)}", file=sys.stderr)
    started = time.monotonic()
    with process:
        try:
            process.wait_ready()
        except server.ServerError as exc:  # e.g. no torch for the baseline: the other server still runs
            reason = " ".join(str(exc).split())[-600:]
            out.errors = {scenario.key: f"server did not start: {reason}" for scenario in SCENARIOS}
            print(f"[{name}] {reason}", file=sys.stderr)
            return out
        out.ready_s = time.monotonic() - started
        out.allowed_cpus = process.allowed_cpus()
        out.processes = process.processes()
        out.scale = out.processes if scale is None else scale
        print(f"[{name}] {out.processes} server process(es), pids {process.pids()}", file=sys.stderr)
        markings = list(manifest.road.markings)
        for scenario in out.scenarios():
            if scenario.service_only and name != "service":
                continue  # "—" in the table: nothing to compare with
            process.wait_idle()  # a backlog from the previous scenario is not this one's load
            before = (process.cpu_seconds(), server.machine_cpu_busy_seconds(), _children_cpu_s(resource))
            t0 = time.monotonic()
            try:
                out.results[scenario.key] = run_scenario(scenario, process, client, args, markings)
            except Exception as exc:  # recorded and shown; the other scenarios still run
                out.errors[scenario.key] = f"{type(exc).__name__}: {str(exc).strip()[-600:]}"
                print(f"[{name}] {scenario.key} failed: {out.errors[scenario.key]}", file=sys.stderr)
            wall = time.monotonic() - t0
            server_s = process.cpu_seconds() - before[0]
            busy_s = server.machine_cpu_busy_seconds() - before[1]
            client_s = _children_cpu_s(resource) - before[2]
            out.cpu[scenario.key] = {
                "server_cores": server_s / wall,
                "client_cores": client_s / wall,
                "other_cores": max(0.0, busy_s - server_s - client_s) / wall,
            }
            summary = out.results.get(scenario.key, {})
            print(f"[{name}] {scenario.key}: {_one_line(summary)}", file=sys.stderr)
            out.peak_pss_bytes = max(out.peak_pss_bytes or 0, process.pss_bytes())
        out.peak_rss_bytes = process.peak_rss_bytes()
    return out


def run_scenario(scenario: Scenario, process, client: str, args: argparse.Namespace, markings: list) -> dict:
    """One scenario's results; a mixed one runs its two load generators at once, each in its own
    process, and returns both sides' results, prefixed `stream_` and `rest_`."""
    from concurrent.futures import ThreadPoolExecutor

    from benchmarks import load

    timeout = 240.0 + args.warmup_s + args.duration_s + MIXED_FILL_S
    if scenario.kind != "mixed":
        return load.run_in_subprocess(scenario_spec(scenario, process, client, args, markings), timeout_s=timeout)
    streams = replace(scenario, kind="stream")
    rest = replace(scenario, kind="http", concurrency=scenario.rest_clients, tracks=1)
    rest_spec = {**scenario_spec(rest, process, client, args, markings), "warmup_s": args.warmup_s + MIXED_FILL_S}
    with ThreadPoolExecutor(2) as pool:
        stream_future = pool.submit(
            load.run_in_subprocess, scenario_spec(streams, process, client, args, markings), timeout
        )
        rest_future = pool.submit(load.run_in_subprocess, rest_spec, timeout)
        stream_result, rest_result = stream_future.result(), rest_future.result()
    return {
        **{f"stream_{k}": v for k, v in stream_result.items()},
        **{f"rest_{k}": v for k, v in rest_result.items()},
    }


def scenario_spec(scenario: Scenario, process, client: str, args: argparse.Namespace, markings: list) -> dict:
    """The load generator's spec for one (http or stream) scenario against one server."""
    base = {"markings": markings, "seed": args.seed, "warmup_s": args.warmup_s, "duration_s": args.duration_s}
    if scenario.kind == "http":
        return {
            **base,
            "kind": "http",
            "url": process.url + "/v1/predict",
            "client": client,
            "concurrency": scenario.concurrency,
            "tracks_per_request": scenario.tracks,
            "world": scenario.world,
        }
    return {
        **base,
        "kind": "stream",
        "url": f"ws://127.0.0.1:{process.port}/v1/stream" + ("?compact=true" if scenario.compact else ""),
        "connections": scenario.concurrency,
        "tracks_per_connection": scenario.tracks,
        "rate_hz": STREAM_RATE_HZ,
        "grace_s": STREAM_GRACE_S,
        "ws_compression": scenario.ws_compression,
    }


def _children_cpu_s(resource) -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # the finished load generators (and wrk)
    return usage.ru_utime + usage.ru_stime


def _one_line(result: dict[str, Any]) -> str:
    keys = ("requests_per_s", "tracks_per_s", "p50_ms", "p99_ms", "frames", "late", "dropped")
    keys = (*keys, *(f"stream_{k}" for k in keys[2:]), *(f"rest_{k}" for k in keys[:4]))
    return ", ".join(f"{k}={_fmt(result[k])}" for k in keys if k in result) or "no result"


# The machine ----------------------------------------------------------------------------------------


def _loadavg() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def _version(dist: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def describe_machine(client: str) -> dict[str, Any]:
    """CPU, cores, memory, versions, load: what the numbers depend on."""
    import os
    import platform
    import subprocess
    from datetime import UTC, datetime

    cpu_model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu_model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_total_gib = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                mem_total_gib = int(line.split()[1]) / 2**20
    except OSError:
        pass
    if client == "wrk":
        done = subprocess.run(["wrk", "--version"], capture_output=True, text=True)
        client_desc = " ".join((done.stdout + done.stderr).split()[:2])
    else:
        client_desc = f"httpx {_version('httpx')} (asyncio, one connection per client)"
    try:
        revision = subprocess.run(
            ["git", "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
    except (OSError, subprocess.TimeoutExpired):
        revision = ""
    return {
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu_model": cpu_model,
        "cpu_count": os.cpu_count(),
        "mem_total_gib": mem_total_gib,
        "kernel": platform.release(),
        "python": platform.python_version(),
        "versions": {
            d: _version(d)
            for d in ("onnxruntime", "torch", "numpy", "fastapi", "starlette", "uvicorn", "pydantic", "websockets")
        },
        "uvloop": _version("uvloop"),
        "httptools": _version("httptools"),
        "client": client_desc,
        "revision": revision or "unknown",
        "load_before": _loadavg(),
    }


# The report -----------------------------------------------------------------------------------------


def _shown(path: Path) -> Path:
    """path relative to the working directory when it is inside it (the repository's store)."""
    try:
        return path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return path


def _fmt(value: Any, digits: int | None = None) -> str:
    if value is None:
        return "—"
    if isinstance(value, float):
        if math.isinf(value):
            return "∞"
        if digits is None:
            digits = 2 if abs(value) < 10 else (1 if abs(value) < 100 else 0)
        return f"{value:,.{digits}f}"
    if isinstance(value, int):
        return f"{value:,}"
    return str(value)


def _ratio(service: float | None, baseline: float | None) -> float | None:
    if service is None or baseline is None:
        return None
    if baseline == 0:
        return math.inf if service > 0 else None
    return service / baseline


@dataclass(frozen=True)
class Row:
    scenario: str
    metric: str
    key: str
    unit: str
    higher_is_better: bool


ROWS = (
    Row("single", "p50", "p50_ms", "ms", False),
    Row("single", "p99", "p99_ms", "ms", False),
    Row("single", "throughput", "requests_per_s", "req/s", True),
    Row("single_world", "p50", "p50_ms", "ms", False),
    Row("single_world", "p99", "p99_ms", "ms", False),
    Row("single_world", "throughput", "requests_per_s", "req/s", True),
    Row("c32", "p50", "p50_ms", "ms", False),
    Row("c32", "p99", "p99_ms", "ms", False),
    Row("c32", "throughput", "requests_per_s", "req/s", True),
    Row("batch64", "throughput", "tracks_per_s", "track predictions/s", True),
    Row("batch64", "p50", "p50_ms", "ms", False),
    Row("batch64", "p99", "p99_ms", "ms", False),
    Row("ws200", "frame-to-answer p50", "p50_ms", "ms", False),
    Row("ws200", "frame-to-answer p99", "p99_ms", "ms", False),
    Row("ws200", "frames late", "late", "frames", False),
    Row("ws200", "frames dropped", "dropped", "frames", False),
    Row("ws200", "frames skipped", "skipped", "frames", False),
    Row("ws200", "answered in time", "on_time_tracks_per_s", "track predictions/s", True),
    Row("ws200_compact", "frame-to-answer p50", "p50_ms", "ms", False),
    Row("ws200_compact", "frame-to-answer p99", "p99_ms", "ms", False),
    Row("ws200_compact", "frames late", "late", "frames", False),
    Row("ws200_compact", "frames dropped", "dropped", "frames", False),
    Row("ws200_compact", "frames skipped", "skipped", "frames", False),
    Row("ws10x20", "frame-to-answer p50", "p50_ms", "ms", False),
    Row("ws10x20", "frame-to-answer p99", "p99_ms", "ms", False),
    Row("ws10x20", "frames late", "late", "frames", False),
    Row("ws10x20", "frames dropped", "dropped", "frames", False),
    Row("ws10x20", "frames skipped", "skipped", "frames", False),
    Row("ws10x20", "answered in time", "on_time_tracks_per_s", "track predictions/s", True),
    Row("mixed", "stream frame-to-answer p50", "stream_p50_ms", "ms", False),
    Row("mixed", "stream frame-to-answer p99", "stream_p99_ms", "ms", False),
    Row("mixed", "stream frames late", "stream_late", "frames", False),
    Row("mixed", "stream frames dropped", "stream_dropped", "frames", False),
    Row("mixed", "stream frames skipped", "stream_skipped", "frames", False),
    Row("mixed", "REST throughput", "rest_requests_per_s", "req/s", True),
    Row("mixed", "REST p50", "rest_p50_ms", "ms", False),
    Row("mixed", "REST p99", "rest_p99_ms", "ms", False),
    Row("mixed200", "stream frame-to-answer p50", "stream_p50_ms", "ms", False),
    Row("mixed200", "stream frame-to-answer p99", "stream_p99_ms", "ms", False),
    Row("mixed200", "stream frames late", "stream_late", "frames", False),
    Row("mixed200", "stream frames dropped", "stream_dropped", "frames", False),
    Row("mixed200", "stream frames skipped", "stream_skipped", "frames", False),
    Row("mixed200", "REST throughput", "rest_requests_per_s", "req/s", True),
    Row("mixed200", "REST answered 200", "rest_requests", "requests", True),
    Row("mixed200", "REST answered otherwise (503: refused)", "rest_errors", "requests", False),
    Row("mixed200", "REST p99", "rest_p99_ms", "ms", False),
)
FRAME_COUNTS = ("late", "dropped", "skipped", "stream_late", "stream_dropped", "stream_skipped")
"""Row keys counted in frames, shown as "k of n" beside the scenario's frames."""
THROUGHPUT_KEYS = {
    "single": "requests_per_s",
    "c32": "requests_per_s",
    "batch64": "tracks_per_s",
    "ws200": "on_time_tracks_per_s",
    "ws10x20": "on_time_tracks_per_s",
}
SCENARIO_TITLES = {s.key: s.title for s in SCENARIOS}
"""Titles at the reference scale (REFERENCE_PROCESSES processes); a run's own: `titles(run)`."""


def titles(run: ServerRun) -> dict[str, str]:
    """Scenario titles with the counts the run used."""
    return {s.key: s.title for s in run.scenarios()}


def _value(run: ServerRun, scenario: str, key: str) -> Any:
    if scenario in run.errors:
        return "failed"
    return run.results.get(scenario, {}).get(key)


def _cell(run: ServerRun, row: Row) -> str:
    value = _value(run, row.scenario, row.key)
    if row.key in FRAME_COUNTS and isinstance(value, int):
        frames = "stream_frames" if row.key.startswith("stream_") else "frames"
        return f"{value:,} of {run.results[row.scenario][frames]:,}"
    return _fmt(value)


def goals(service: ServerRun, baseline: ServerRun) -> list[tuple[str, bool | None, str]]:
    """(goal, met (None: not measured), measured value) for every goal set for the service
    (benchmarks/goals.py): the absolute ones, which a 2-core host must reach on its own, then per
    scenario the margin over the naive baseline measured in the same run."""

    def v(scenario: str, key: str) -> Any:
        value = _value(service, scenario, key)
        return None if value == "failed" else value

    def stream_goal(key: str, p99_goal=STREAM_P99, prefix: str = "") -> tuple[str, bool | None, str]:
        p99, late, dropped, skipped, frames = (
            v(key, prefix + k) for k in ("p99_ms", "late", "dropped", "skipped", "frames")
        )
        lost = None if late is None or dropped is None else late + dropped + (skipped or 0)
        return (
            f"{title[key]}: {p99_goal.label}, {STREAM_LOST.label}",
            all_met(p99_goal.met(p99), STREAM_LOST.met(lost)),
            f"p99 {_fmt(p99)} ms, {_fmt(late)} late, {_fmt(dropped)} dropped and {_fmt(skipped)} skipped of "
            f"{_fmt(frames)}",
        )

    def rest_share_goal(key: str) -> tuple[str, bool | None, str]:
        beside, alone = v(key, "rest_requests_per_s"), v("c32", "requests_per_s")
        share = None if beside is None or not alone else beside / alone
        return (
            f"{title[key]}: {REST_SHARE.label}",
            REST_SHARE.met(share),
            f"{_fmt(beside)} req/s, ×{_fmt(share)} of {_fmt(alone)}",
        )

    title = titles(service)
    flat_p50, flat_p99, world_p50 = v("single", "p50_ms"), v("single", "p99_ms"), v("single_world", "p50_ms")
    world_ratio = _ratio(world_p50, flat_p50)
    memory = service.peak_pss_bytes
    rss = service.peak_rss_bytes
    out = [
        (f"single track: {SINGLE_P50.label}", SINGLE_P50.met(flat_p50), f"{_fmt(flat_p50)} ms"),
        (f"single track: {SINGLE_P99.label}", SINGLE_P99.met(flat_p99), f"{_fmt(flat_p99)} ms"),
        (
            f"single track in world coordinates: {WORLD_P50.label}",
            WORLD_P50.met(world_ratio),
            f"{_fmt(world_p50)} ms, ×{_fmt(world_ratio)}",
        ),
        (
            f"{title['c32']}: {CONCURRENT_THROUGHPUT.label}",
            CONCURRENT_THROUGHPUT.met(v("c32", "requests_per_s")),
            f"{_fmt(v('c32', 'requests_per_s'))} req/s",
        ),
        (
            f"{title['c32']}: {CONCURRENT_P99.label}",
            CONCURRENT_P99.met(v("c32", "p99_ms")),
            f"{_fmt(v('c32', 'p99_ms'))} ms",
        ),
        (
            f"batched: {BATCHED_THROUGHPUT.label}",
            BATCHED_THROUGHPUT.met(v("batch64", "tracks_per_s")),
            f"{_fmt(v('batch64', 'tracks_per_s'))} track predictions/s",
        ),
        stream_goal("ws200"),
        stream_goal("ws200_compact"),
        stream_goal("ws10x20", MANY_STREAMS_P99),
        stream_goal("mixed200", STREAM_BESIDE_REST_P99, "stream_"),
        rest_share_goal("mixed200"),
        (
            f"whole service (all {service.processes} processes): {MEMORY.label}",
            MEMORY.met(None if memory is None else memory / 1e6),
            "—"
            if memory is None
            else f"{memory / 1e6:,.0f} MB PSS; peak RSS summed over the processes {_fmt(rss and rss / 1e6)} MB",
        ),
    ]
    for scenario, key in THROUGHPUT_KEYS.items():
        s, b = v(scenario, key), _value(baseline, scenario, key)
        b = None if b == "failed" else b
        s99, b99 = v(scenario, "p99_ms"), _value(baseline, scenario, "p99_ms")
        ratio = _ratio(s, b)
        if s == 0:
            met, text = False, f"service answered nothing in time (baseline {_fmt(b)})"
        elif ratio is None:
            met, text = None, "not measured"
        else:
            # A baseline that answered nothing has no p99: any answered p99 is lower.
            p99_ok = s99 is not None and (b99 in (None, "failed") or s99 <= b99)
            met = BASELINE_THROUGHPUT.met(ratio) and p99_ok
            text = f"×{_fmt(ratio)} throughput, p99 {_fmt(s99)} vs {_fmt(b99 if b99 != 'failed' else None)} ms"
        out.append((f"{title[scenario]}: {BASELINE_THROUGHPUT.label} at an equal or lower p99", met, text))
    return out


def render_report(
    command: str,
    context: dict[str, Any],
    manifest: Manifest,
    model_dir: Path,
    runs: list[ServerRun],
    args: argparse.Namespace,
    client: str,
) -> str:
    from benchmarks import load

    service, baseline = runs
    versions = ", ".join(f"{k} {v}" for k, v in context["versions"].items() if v)
    loop = f"uvloop {context['uvloop']}" if context["uvloop"] else "asyncio"
    parser = f"httptools {context['httptools']}" if context["httptools"] else "h11"
    trained = manifest.trained_on.kind
    model_note = " — **untrained weights**: timings as the shipped architecture, answers meaningless" * (
        trained == "none"
    )
    lines = [
        "# Benchmark: the service against a naive baseline on 2 cores",
        "",
        f"Made by `{command}` on {context['date']} (revision {context['revision']}).",
        "",
        "## Machine",
        "",
        f"- CPU: {context['cpu_model']}, {context['cpu_count']} cores; memory {_fmt(context['mem_total_gib'])} GiB; "
        f"Linux {context['kernel']}",
        f"- Python {context['python']}; {versions}; uvicorn on {loop} and {parser}",
        f"- Model: {manifest.name}/{manifest.version} from `{_shown(model_dir)}`{model_note}",
        f"- Servers pinned to cores {service.allowed_cpus} (service) and {baseline.allowed_cpus} (baseline) with "
        "taskset; each ran alone, the service first.",
        f"- Service: {service.processes} server process(es) on one port ("
        + ("`trajpred serve`'s default, one per core it may use" if args.processes is None else "`--processes`")
        + f"), a supervisor above them when more than one; baseline: {baseline.processes} process. Scenarios "
        f"scaled for {service.scale} processes (counts as written up to {REFERENCE_PROCESSES}; both servers get "
        "the same load). Memory and CPU are the sums over a server's processes.",
        f"- Load generator: {context['client']} for REST, websockets {context['versions'].get('websockets')} for "
        "streams (offering permessage-deflate unless said otherwise), in processes "
        "of its own **on the same 2 cores as the server**: its CPU is taken from the server's (see the CPU table).",
        f"- Load average (1, 5, 15 min) before: {context['load_before']}, after: {context['load_after']}. "
        "Other processes on the machine take CPU from both servers alike; see `other` below.",
        f"- {_fmt(args.duration_s)} s measured per scenario after {_fmt(args.warmup_s)} s of warm-up; closed-loop "
        f"clients; tracks: constant-speed vehicles on the model's lanes with 5 cm position noise, answers with all "
        f"three modes. A stream frame is late when its answer comes after the next frame is due, dropped when it "
        f"has no answer {_fmt(STREAM_GRACE_S)} s after the last frame was due.",
        f"- World coordinates: the same tracks wrapped onto a curve of {_fmt(load.WORLD_RADIUS_M)} m radius, each "
        f"request with the road: a reference line of {load.world_line_points()} points, one every "
        f"{_fmt(load.WORLD_LINE_SPACING_M)} m, and the model's lane markings.",
        "",
        "## Results",
        "",
        "| scenario | metric | service | baseline | service ÷ baseline |",
        "|---|---|---:|---:|---:|",
    ]
    title = titles(service)
    for row in ROWS:
        s, b = _value(service, row.scenario, row.key), _value(baseline, row.scenario, row.key)
        ratio = _ratio(s, b) if isinstance(s, int | float) and isinstance(b, int | float) else None
        ratio_text = "" if row.key in FRAME_COUNTS else _fmt(ratio)
        lines.append(
            f"| {title[row.scenario]} | {row.metric} ({row.unit}) | {_cell(service, row)} | "
            f"{_cell(baseline, row)} | {ratio_text} |"
        )
    rss = [None if r.peak_rss_bytes is None else r.peak_rss_bytes / 1e6 for r in runs]
    pss = [None if r.peak_pss_bytes is None else r.peak_pss_bytes / 1e6 for r in runs]
    lines.append(f"| server, all processes | peak RSS (MB) | {_fmt(rss[0])} | {_fmt(rss[1])} | {_fmt(_ratio(*rss))} |")
    lines.append(f"| server, all processes | PSS (MB) | {_fmt(pss[0])} | {_fmt(pss[1])} | {_fmt(_ratio(*pss))} |")
    lines += [
        "",
        "Ratios above 1 are better for throughputs, below 1 for latencies. Latencies are the client's: from "
        "sending the request (or frame) to having read its whole answer.",
        "",
        "Memory: peak RSS is each process's peak resident set (VmHWM) summed over the server's processes, an "
        "upper bound that counts every page the processes share (the modules a supervisor loaded before forking) "
        "once per process; PSS counts a page shared by k processes 1/k in each, so its sum is what the server "
        "occupies, as a memory cgroup counts it. PSS is the largest sum of /proc/PID/smaps_rollup sampled after "
        "each scenario.",
        "",
        "## Goals",
        "",
        "| goal | | measured |",
        "|---|---|---|",
    ]
    for goal, met, measured in goals(service, baseline):
        verdict = "not measured" if met is None else ("met" if met else "**missed**")
        lines.append(f"| {goal} | {verdict} | {measured} |")
    lines += [
        "",
        "## CPU during each scenario (cores busy on average)",
        "",
        "| scenario | service: server | load generator | other | baseline: server | load generator | other |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for scenario in service.scenarios():
        cells = []
        for r in runs:
            c = r.cpu.get(scenario.key, {})
            cells += [_fmt(c.get("server_cores")), _fmt(c.get("client_cores")), _fmt(c.get("other_cores"))]
        lines.append(f"| {scenario.title} | " + " | ".join(cells) + " |")
    ready = ", ".join(f"{r.name} {_fmt(r.ready_s)} s" for r in runs)
    lines += ["", f"Start-up until /readyz answered 200: {ready}."]
    failures = [(r.name, k, e) for r in runs for k, e in r.errors.items()]
    if failures:
        lines += ["", "## Failures", ""] + [f"- {name}, {key}: `{error}`" for name, key, error in failures]
    return "\n".join(lines) + "\n"
