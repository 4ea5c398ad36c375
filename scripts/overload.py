"""Overload a real `trajpred serve` past its capacity, for a bounded time, on loopback only.

    python scripts/overload.py [--model-dir DIR] [--seconds 20] [--factor 2.5]

1. Measures capacity: closed-loop clients sending 64-track requests for a few seconds.
2. Sends requests open-loop at `factor` x that rate for `seconds`: the service must answer 503
   with Retry-After at once for what it cannot take, rather than queue without bound.
3. After the load stops, sends single requests and reports how soon latency is back to normal.

Where a slow answer waited is printed too: how far the client fell behind its own schedule (it
shares the server's cores), the server's own time per request (its latency histogram, from the
request's arrival in the app to its answer), and the deepest accept queue of the server's listening
sockets (connections the kernel holds that no process has taken yet), sampled every 0.25 s.

Checks, each printed as held / BROKEN (exit code 1 if any broke): every request got exactly one
answer (200 or 503, nothing lost, no transport error); every 200 answers its own request's tracks
in order (track ids are unique per request, so an answer given twice or to the wrong request
would show); 503s carry Retry-After and come fast; resident memory stays bounded; latency
recovers within seconds. Every loop is bounded in count and time; traffic goes to 127.0.0.1 only.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.manifest import load_manifest  # noqa: E402
from app.settings import Settings  # noqa: E402
from benchmarks.load import history_tracks  # noqa: E402
from benchmarks.raw_http import RawHttpError, RawHttpPool  # noqa: E402
from benchmarks.server import ServerProcess, service_process  # noqa: E402

TRACKS_PER_REQUEST = 64
MAX_IN_FLIGHT = 512  # client-side cap on open requests, far above what the server admits
FAST_503_MS = 1000.0  # a refusal must beat the time a driving stack would wait for an answer
RSS_LIMIT_MB = 400.0  # "bounded": the idle server is ~170 MB; unbounded queueing would pass this


def body_for(request_id: int, markings: list[float]) -> tuple[bytes, list[str]]:
    """A 64-track request whose track ids name the request: (JSON body, expected ids in order)."""
    tracks = history_tracks(TRACKS_PER_REQUEST, markings, seed=request_id % 50)
    ids = [f"r{request_id}-t{i}" for i in range(len(tracks))]
    for track, track_id in zip(tracks, ids, strict=True):
        track["track_id"] = track_id
    return json.dumps({"tracks": tracks}).encode(), ids


async def measure_capacity(port: int, markings: list[float], seconds: float, clients: int = 8) -> float:
    """Requests/s that closed-loop clients get answered (200) in `seconds`."""
    done = 0
    deadline = time.monotonic() + seconds
    bodies = [body_for(10_000_000 + i, markings)[0] for i in range(clients)]  # built before the clock
    pools = [RawHttpPool("127.0.0.1", port) for _ in range(clients)]  # one connection per client

    async def loop(k: int) -> None:
        nonlocal done
        while time.monotonic() < deadline:
            status, _, _ = await pools[k].post("/v1/predict", bodies[k])
            done += status == 200

    try:
        await asyncio.gather(*(loop(k) for k in range(clients)))
    finally:
        for pool in pools:
            await pool.close()
    return done / seconds


async def overload(server: ServerProcess, markings: list[float], rate: float, seconds: float) -> dict:
    """Open-loop requests at `rate`/s for `seconds`; every answer checked against its request."""
    results: list[dict] = []
    rss: list[float] = []
    lag: list[float] = []
    accept_queue: list[int] = []
    in_flight = asyncio.Semaphore(MAX_IN_FLIGHT)
    bodies = [body_for(i, markings) for i in range(50)]  # pre-serialised; ids rewritten below
    # Not httpx: the generator shares the server's cores, and httpx's CPU per request made it fall
    # behind its schedule by tens of seconds on a 2-process server (benchmarks/raw_http.py).
    client = RawHttpPool("127.0.0.1", server.port)
    try:

        async def one(request_id: int) -> None:
            template, template_ids = bodies[request_id % len(bodies)]
            # Unique ids per request: the template's ids "r<k>-" become "r<request_id>-".
            prefix = f"r{request_id % len(bodies)}-"
            body = template.replace(f'"{prefix}'.encode(), f'"q{request_id}-'.encode())
            ids = [f"q{request_id}-" + t[len(prefix) :] for t in template_ids]
            started = time.monotonic()
            lag.append(started - (start + request_id / rate))  # behind the open-loop schedule, s
            try:
                status, headers, content = await client.post("/v1/predict", body)
            except RawHttpError as exc:
                results.append({"id": request_id, "status": "transport", "error": repr(exc)})
                return
            finally:
                in_flight.release()
            entry = {"id": request_id, "status": status, "latency_s": time.monotonic() - started}
            if status == 200:
                # Checked after the run: parsing 200 kB answers here would slow this client, which
                # shares the server's cores, and its delays would count as the server's latency.
                entry["body"], entry["ids"] = content, ids
            elif status == 503:
                entry["retry_after"] = headers.get("retry-after")
            results.append(entry)

        async def sample_rss() -> None:
            while True:
                rss.append(server.rss_bytes() / 2**20)
                accept_queue.append(await asyncio.to_thread(accept_queue_depth, server.port))
                await asyncio.sleep(0.25)

        sampler = asyncio.create_task(sample_rss())
        tasks = []
        start = time.monotonic()
        n = int(rate * seconds)
        for i in range(n):
            # Open loop: request i is due at start + i / rate, whatever the answers do.
            delay = start + i / rate - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            await in_flight.acquire()
            tasks.append(asyncio.create_task(one(i)))
        # The client shares the server's cores and can fall behind its schedule: this, not `rate`,
        # is the load it really offered.
        sending_s = time.monotonic() - start
        await asyncio.wait_for(asyncio.gather(*tasks), timeout=60.0)
        wall_s = time.monotonic() - start
        sampler.cancel()
    finally:
        await client.close()
    for entry in results:
        if "body" in entry:
            got = [p["track_id"] for p in json.loads(entry.pop("body"))["predictions"]]
            entry["matches"] = got == entry.pop("ids")
    return {
        "results": results,
        "sent": n,
        "sending_s": sending_s,
        "rss_mb": rss,
        "wall_s": wall_s,
        "lag_s": lag,
        "accept_queue": accept_queue,
    }


def accept_queue_depth(port: int) -> int:
    """The longest accept queue (Recv-Q of a listening socket) on the port now: connections
    completed by the kernel and not yet taken by the server process that owns the socket."""
    try:
        out = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.TimeoutExpired):
        return -1
    depths = [int(line.split()[1]) for line in out.splitlines() if len(line.split()) > 1]
    return max(depths, default=0)


def server_predict_seconds(url: str) -> dict[float, int]:
    """The server's cumulative POST /v1/predict latency histogram: {bucket's upper bound s: count}."""
    text = httpx.get(url + "/metrics", timeout=10.0).text
    counts = {}
    for line in text.splitlines():
        if line.startswith("trajpred_http_request_duration_seconds_bucket{") and 'route="/v1/predict"' in line:
            bound = re.search(r'le="([^"]+)"', line)
            if bound:
                counts[float(bound.group(1))] = int(float(line.split()[-1]))
    return counts


def histogram_quantile(before: dict[float, int], after: dict[float, int], q: float) -> float:
    """The upper bound (s) of the bucket holding the q-quantile of what was observed in between."""
    bounds = sorted(after)
    total = after[bounds[-1]] - before.get(bounds[-1], 0)
    for bound in bounds:
        if after[bound] - before.get(bound, 0) >= q * total:
            return bound
    return float("inf")


async def recovery(url: str, markings: list[float], seconds: float) -> list[tuple[float, float]]:
    """(time since load stopped s, single-request latency ms) for `seconds`, one request at a time."""
    points = []
    start = time.monotonic()
    async with httpx.AsyncClient(base_url=url, timeout=30.0) as client:
        i = 0
        while time.monotonic() - start < seconds:
            body, _ = body_for(20_000_000 + i, markings)
            t0 = time.monotonic()
            r = await client.post("/v1/predict", content=body, headers={"content-type": "application/json"})
            if r.status_code == 200:
                points.append((t0 - start, 1000 * (time.monotonic() - t0)))
            i += 1
            await asyncio.sleep(0.05)
    return points


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model-dir", type=Path, default=None, help="default: the model `trajpred serve` would serve")
    parser.add_argument("--seconds", type=float, default=20.0, help="duration of the overload (at most 120)")
    parser.add_argument("--factor", type=float, default=2.5, help="offered load / measured capacity")
    args = parser.parse_args(argv)
    seconds = min(args.seconds, 120.0)
    model_dir = args.model_dir or Settings().resolve_model_dir()  # what `trajpred serve` would serve
    markings = load_manifest(model_dir).road.markings

    server = service_process(model_dir, "trajpred-overload-")
    with server:
        server.wait_ready()
        url = server.url
        base = asyncio.run(recovery(url, markings, 2.0))
        normal_ms = statistics.median(ms for _, ms in base)
        capacity = asyncio.run(measure_capacity(server.port, markings, 5.0))
        rate = args.factor * capacity
        print(
            f"capacity {capacity:.0f} req/s of {TRACKS_PER_REQUEST} tracks; offering {rate:.0f} req/s for {seconds} s"
        )
        histogram_before = server_predict_seconds(url)
        run = asyncio.run(overload(server, markings, rate, seconds))
        histogram_after = server_predict_seconds(url)
        after = asyncio.run(recovery(url, markings, 5.0))
        exit_code = server.stop()

    results = run["results"]
    by_status: dict = {}
    for r in results:
        by_status[r["status"]] = by_status.get(r["status"], 0) + 1
    ok = [r for r in results if r["status"] == 200]
    refused = [r for r in results if r["status"] == 503]
    refused_ms = sorted(1000 * r["latency_s"] for r in refused)
    ok_ms = sorted(1000 * r["latency_s"] for r in ok)
    recovered_at = next((t for t, ms in after if ms <= 2 * normal_ms), None)

    def pct(values: list[float], q: float) -> float:
        return values[min(len(values) - 1, int(q * len(values)))] if values else float("nan")

    answered_once = len(results) == run["sent"] and len({r["id"] for r in results}) == run["sent"]
    checks = [
        ("every request answered exactly once", answered_once),
        ("no transport errors (nothing lost)", by_status.get("transport", 0) == 0),
        ("only 200 or 503", set(by_status) <= {200, 503}),
        ("every 200 answers its own tracks, in order", all(r["matches"] for r in ok)),
        ("the service refused part of the overload", len(refused) > 0),
        ("every 503 carries Retry-After", all(r.get("retry_after") for r in refused)),
        (f"503s come fast (p99 under {FAST_503_MS:.0f} ms)", pct(refused_ms, 0.99) < FAST_503_MS),
        (f"peak RSS under {RSS_LIMIT_MB:.0f} MB", max(run["rss_mb"]) < RSS_LIMIT_MB),
        ("latency back within 2x normal within 5 s", recovered_at is not None),
        ("server exited cleanly on SIGTERM", exit_code == 0),
    ]  # fmt: skip
    offered = run["sent"] / run["sending_s"]
    print(
        f"sent {run['sent']} requests in {run['sending_s']:.1f} s ({offered:.0f} req/s offered, "
        f"{offered / capacity:.1f} x capacity), all answered after {run['wall_s']:.1f} s; by status: {by_status}"
    )
    print(f"200: p50 {pct(ok_ms, 0.5):.1f} ms, p99 {pct(ok_ms, 0.99):.1f} ms ({len(ok) * TRACKS_PER_REQUEST} tracks)")
    print(f"503: p50 {pct(refused_ms, 0.5):.1f} ms, p99 {pct(refused_ms, 0.99):.1f} ms")
    print(f"server RSS during overload: max {max(run['rss_mb']):.0f} MB (start {run['rss_mb'][0]:.0f} MB)")
    lag_ms = sorted(1000 * x for x in run["lag_s"])
    print(f"the client behind its schedule when sending: p50 {pct(lag_ms, 0.5):.1f} ms, p99 {pct(lag_ms, 0.99):.1f} ms")
    server_p50, server_p99 = (histogram_quantile(histogram_before, histogram_after, q) for q in (0.5, 0.99))
    print(
        f"the server's own time per request (arrival in the app to answer, all statuses): p50 at most "
        f"{1000 * server_p50:.0f} ms, p99 at most {1000 * server_p99:.0f} ms (histogram buckets)"
    )
    print(f"deepest accept queue sampled: {max(run['accept_queue'], default=0)} connections")
    print(f"single-request latency: normal {normal_ms:.1f} ms; after the load, first back under 2x at {recovered_at} s")
    for r in [r for r in results if r["status"] == "transport"][:3]:
        print(f"transport error on request {r['id']}: {r['error']}")
    for text, held in checks:
        print(f"  {'held  ' if held else 'BROKEN'} {text}")
    return 0 if all(held for _, held in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
