"""Soak a real `trajpred serve` under steady mixed load, for a bounded time, on loopback only.

    python scripts/soak.py [--model-dir DIR] [--seconds 120]

Steady load, below capacity: 8 REST clients sending 1- to 64-track requests in a closed loop
with a pause between requests, and 4 WebSocket streams of 20 tracks at 10 Hz. Every second it
samples the server's resident memory and open file descriptors.

Checks, each printed as held / BROKEN (exit code 1 if any broke): every request answered 200
with its own tracks, every frame answered; resident memory grew by less than RSS_GROWTH_MB over
the second half of the run (a leak shows as steady growth; the first half lets allocator arenas
and caches warm up); open file descriptors at the end as at the start of the second half; p99
latency of the last third within 2 x that of the first third. Every loop is bounded in time.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

import httpx
import websockets

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.core.manifest import load_manifest  # noqa: E402
from app.core.road import lane_centres, validate_markings  # noqa: E402
from app.settings import Settings  # noqa: E402
from benchmarks.load import history_tracks, percentile_ms  # noqa: E402
from benchmarks.server import ServerProcess, service_process  # noqa: E402

REST_CLIENTS = 8
REST_PAUSE_S = 0.02  # between one client's requests: well below capacity
STREAMS = 4
STREAM_TRACKS = 20
RSS_GROWTH_MB = 10.0


def p99(latencies_ms: list[float]) -> float:
    value = percentile_ms([ms / 1000 for ms in latencies_ms], 99)
    return float("nan") if value is None else value


async def soak(server: ServerProcess, markings: list[float], seconds: float) -> dict:
    url = server.url
    start = time.monotonic()
    deadline = start + seconds
    samples: list[tuple[float, float, int]] = []  # (s since start, RSS MB, open fds)
    latencies: list[tuple[float, float]] = []  # (s since start, ms) of REST requests
    problems: list[str] = []
    counts = {"requests": 0, "frames": 0}

    async def rest_client(k: int) -> None:
        async with httpx.AsyncClient(base_url=url, timeout=30.0) as client:
            i = 0
            while time.monotonic() < deadline:
                n = (1, 8, 64)[(k + i) % 3]
                tracks = history_tracks(n, markings, seed=(k * 7 + i) % 40)
                ids = [f"c{k}-r{i}-t{j}" for j in range(n)]
                for track, track_id in zip(tracks, ids, strict=True):
                    track["track_id"] = track_id
                t0 = time.monotonic()
                r = await client.post("/v1/predict", json={"tracks": tracks})
                latencies.append((t0 - start, 1000 * (time.monotonic() - t0)))
                counts["requests"] += 1
                if r.status_code != 200 or [p["track_id"] for p in r.json()["predictions"]] != ids:
                    problems.append(f"client {k} request {i}: {r.status_code} {r.text[:200]}")
                i += 1
                await asyncio.sleep(REST_PAUSE_S)

    async def stream_client(k: int) -> None:
        centres = lane_centres(validate_markings(markings)).tolist()
        ws_url = url.replace("http://", "ws://") + "/v1/stream"
        async with websockets.connect(ws_url, max_size=None, proxy=None, ping_interval=None) as ws:
            step = 0
            next_due = time.monotonic()
            while time.monotonic() < deadline:
                t = step * 0.1
                # Each track keeps its lane at its own constant speed (10-29 m/s), for the whole run.
                frame = {
                    "t": t,
                    "tracks": [
                        {"track_id": f"s{k}-{i}", "x": centres[i % len(centres)], "y": 20.0 + (10.0 + i) * t}
                        for i in range(STREAM_TRACKS)
                    ],
                }
                await ws.send(json.dumps(frame))
                answer = json.loads(await asyncio.wait_for(ws.recv(), timeout=10.0))
                counts["frames"] += 1
                if "error" in answer:
                    problems.append(f"stream {k} frame {step}: {answer['error']}")
                step += 1
                next_due += 0.1
                await asyncio.sleep(max(0.0, next_due - time.monotonic()))

    async def sampler() -> None:
        while time.monotonic() < deadline:
            samples.append((time.monotonic() - start, server.rss_bytes() / 2**20, server.open_fds()))
            await asyncio.sleep(1.0)

    await asyncio.gather(
        *(rest_client(k) for k in range(REST_CLIENTS)), *(stream_client(k) for k in range(STREAMS)), sampler()
    )
    return {"samples": samples, "latencies": latencies, "problems": problems, **counts}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model-dir", type=Path, default=None, help="default: the model `trajpred serve` would serve")
    parser.add_argument("--seconds", type=float, default=120.0, help="duration (at least 20, at most 3600)")
    args = parser.parse_args(argv)
    seconds = min(max(args.seconds, 20.0), 3600.0)
    model_dir = args.model_dir or Settings().resolve_model_dir()  # what `trajpred serve` would serve
    markings = load_manifest(model_dir).road.markings

    server = service_process(model_dir, "trajpred-soak-")
    with server:
        server.wait_ready()
        run = asyncio.run(soak(server, markings, seconds))
        exit_code = server.stop()

    samples, latencies = run["samples"], run["latencies"]
    half = [s for s in samples if s[0] >= seconds / 2]
    growth = half[-1][1] - half[0][1]
    fds_start, fds_end = half[0][2], half[-1][2]
    first = [ms for t, ms in latencies if t < seconds / 3]
    last = [ms for t, ms in latencies if t >= 2 * seconds / 3]
    checks = [
        ("every request and frame answered, each with its own tracks", not run["problems"]),
        (f"RSS grew under {RSS_GROWTH_MB:.0f} MB over the second half", growth < RSS_GROWTH_MB),
        ("open file descriptors steady over the second half", fds_end <= fds_start),
        ("p99 of the last third within 2 x the first third's", p99(last) <= 2 * p99(first)),
        ("server exited cleanly on SIGTERM", exit_code == 0),
    ]
    print(f"{seconds:.0f} s: {run['requests']} requests, {run['frames']} stream frames")
    print(
        f"RSS {samples[0][1]:.0f} MB at start, {half[0][1]:.1f} -> {half[-1][1]:.1f} MB over the second half; "
        f"open fds {samples[0][2]} at start, {fds_start} -> {fds_end} over the second half"
    )
    print(f"REST p99: first third {p99(first):.1f} ms, last third {p99(last):.1f} ms")
    for problem in run["problems"][:5]:
        print("problem:", problem)
    for text, held in checks:
        print(f"  {'held  ' if held else 'BROKEN'} {text}")
    return 0 if all(held for _, held in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
