"""The load generator of `trajpred bench`: realistic tracks, closed-loop REST clients and 10 Hz
WebSocket streams, run in processes of their own, never the service's code.

REST: wrk (C, a Lua script cycling through pre-built requests) when it is installed, else an
asyncio client on httpx with one connection per simulated client. wrk costs the shared cores far
less per request than any Python client, so it disturbs the server less.
Streams: the `websockets` library, one connection per simulated sensor. Every loop is bounded in
count and in time, and every address is 127.0.0.1.

    python -m benchmarks.load SPEC.json     # prints one line "RESULT {...}" on stdout

Latencies are measured by the client from sending a request (or frame) to having read its whole
answer; percentiles are over the measured window only (after the warm-up).
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from app.core.contract import DT_S, HISTORY_STEPS, HORIZON_STEPS, INTENTIONS
from benchmarks.arc import arc_world

RESULT_PREFIX = "RESULT "
MAX_REQUESTS_PER_CLIENT = 1_000_000
"""Bound on any client's loop besides its deadline."""
HARD_STOP_AFTER_S = 60.0
"""Longest a client goes on past the measured window waiting to measure its first request."""

# Realistic traffic ------------------------------------------------------------------------------

SPEED_RANGE_MPS = (8.0, 30.0)  # congested to free flow on I-80
POSITION_NOISE_M = 0.05  # a good tracker's jitter; NGSIM's own is larger


def lane_centres(markings: list[float]) -> np.ndarray:
    """(L,) m, centre line of each lane."""
    m = np.asarray(markings, dtype=np.float64)
    return 0.5 * (m[:-1] + m[1:])


def history_tracks(n: int, markings: list[float], seed: int) -> list[dict[str, Any]]:
    """n constant-speed tracks of HISTORY_STEPS steps on the road's lanes, with a slight lateral
    drift and position noise; x, y in m rounded to mm, as a tracker would send them."""
    rng = np.random.default_rng(seed)
    centres = lane_centres(markings)
    k = np.arange(HISTORY_STEPS) * DT_S
    tracks = []
    for i in range(n):
        lane = int(rng.integers(len(centres)))
        # Not on the centre line itself: there both markings are nearest, a knife-edge feature.
        offset = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.7)
        drift = rng.normal(0.0, 0.08)  # m/s, lateral
        speed = rng.uniform(*SPEED_RANGE_MPS)
        x = centres[lane] + offset + drift * k + rng.normal(0.0, POSITION_NOISE_M, k.shape)
        y = rng.uniform(0.0, 400.0) + speed * k + rng.normal(0.0, POSITION_NOISE_M, k.shape)
        tracks.append({"track_id": f"veh-{seed}-{i}", "x": x.round(3).tolist(), "y": y.round(3).tolist()})
    return tracks


def request_bodies(
    tracks_per_request: int, n_bodies: int, markings: list[float], seed: int, world: bool = False
) -> list[bytes]:
    """n_bodies different POST /v1/predict bodies (on the model's road: no lane_markings), or with
    world=True the same tracks in world coordinates with their road (see world_body)."""
    make = world_body if world else (lambda tracks, _: {"tracks": tracks})
    return [
        json.dumps(make(history_tracks(tracks_per_request, markings, seed * 1000 + b), markings)).encode()
        for b in range(n_bodies)
    ]


# World coordinates: the road-aligned tracks wrapped onto a left-hand curve, in closed form here
# (the load generator never runs the service's code), with the road in every request, as a client
# with a map would send it.
WORLD_RADIUS_M = 750.0
WORLD_LINE_SPACING_M = 5.0
WORLD_LINE_S_M = (-20.0, 620.0)  # the histories' s lie in 0..547 m (history_tracks), noise aside


def world_line_points() -> int:
    """Points in the world scenario's reference line."""
    return int(round((WORLD_LINE_S_M[1] - WORLD_LINE_S_M[0]) / WORLD_LINE_SPACING_M)) + 1


def world_body(tracks: list[dict[str, Any]], markings: list[float]) -> dict[str, Any]:
    """Road-aligned tracks (x lateral, y along) as a world-coordinate request on the curve."""
    s_line = WORLD_LINE_S_M[0] + WORLD_LINE_SPACING_M * np.arange(world_line_points())
    lx, ly = arc_world(s_line, np.zeros_like(s_line), WORLD_RADIUS_M)
    moved = []
    for t in tracks:
        x, y = arc_world(t["y"], t["x"], WORLD_RADIUS_M)
        moved.append({"track_id": t["track_id"], "x": x.round(3).tolist(), "y": y.round(3).tolist()})
    line = np.c_[lx, ly].round(3).tolist()
    return {"tracks": moved, "road": {"reference_line": line, "lane_markings": list(markings)}}


class StreamTraffic:
    """Tracks of one sensor: each keeps its lane at constant speed, weaving gently within it."""

    def __init__(self, n_tracks: int, markings: list[float], seed: int, prefix: str):
        rng = np.random.default_rng(seed)
        centres = lane_centres(markings)
        self.ids = [f"{prefix}-{j}" for j in range(n_tracks)]
        self.centre = centres[rng.integers(len(centres), size=n_tracks)]
        self.offset = rng.choice([-1.0, 1.0], n_tracks) * rng.uniform(0.1, 0.5, n_tracks)
        self.amplitude = rng.uniform(0.0, 0.3, n_tracks)  # m
        self.period = rng.uniform(6.0, 15.0, n_tracks)  # s
        self.phase = rng.uniform(0.0, 2 * math.pi, n_tracks)
        self.speed = rng.uniform(*SPEED_RANGE_MPS, n_tracks)
        self.y0 = rng.uniform(0.0, 400.0, n_tracks)
        self._rng = rng

    def frame(self, t: float) -> str:
        """The StreamFrame message at sensor time t (s)."""
        weave = self.amplitude * np.sin(2 * math.pi * t / self.period + self.phase)
        x = self.centre + self.offset + weave + self._rng.normal(0.0, POSITION_NOISE_M, len(self.ids))
        y = self.y0 + self.speed * t + self._rng.normal(0.0, POSITION_NOISE_M, len(self.ids))
        tracks = [
            {"track_id": tid, "x": xv, "y": yv}
            for tid, xv, yv in zip(self.ids, x.round(3).tolist(), y.round(3).tolist(), strict=True)
        ]
        return json.dumps({"t": round(t, 3), "tracks": tracks})


# Statistics ---------------------------------------------------------------------------------------


def percentile_ms(latencies_s: list[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(latencies_s) * 1e3, q)) if latencies_s else None


def latency_summary(latencies_s: list[float]) -> dict[str, float | None]:
    """p50, p99, mean and max in ms."""
    arr = np.asarray(latencies_s) * 1e3
    if arr.size == 0:
        return {"p50_ms": None, "p99_ms": None, "mean_ms": None, "max_ms": None}
    return {
        "p50_ms": float(np.percentile(arr, 50)),
        "p99_ms": float(np.percentile(arr, 99)),
        "mean_ms": float(arr.mean()),
        "max_ms": float(arr.max()),
    }


def check_predict_answer(body: bytes, n_tracks: int) -> None:
    """Raises AssertionError unless body is a full PredictResponse for n_tracks (all three modes)."""
    answer = json.loads(body)
    predictions = answer["predictions"]
    assert len(predictions) == n_tracks, f"{len(predictions)} predictions for {n_tracks} tracks"
    for p in predictions:
        assert sorted(m["intention"] for m in p["modes"]) == sorted(INTENTIONS), p["modes"]
        assert all(len(m["x"]) == len(m["y"]) == HORIZON_STEPS for m in p["modes"])
        # A compact stream answer has the times once, beside the predictions, and no trajectory.
        times = p["trajectory"]["t"] if "trajectory" in p else answer["horizon_t"]
        assert len(times) == HORIZON_STEPS


# REST with httpx ----------------------------------------------------------------------------------


async def _http_client(
    url: str,
    bodies: list[bytes],
    first: int,
    measure_from: float,
    measure_until: float,
    out: dict[str, list],
) -> None:
    """One simulated client on its own connection: sends its next request once it has read the
    whole answer. Requests started in [measure_from, measure_until) are measured; a client keeps
    going past measure_until until it has measured one (a slow server), but not past a hard cap."""
    import httpx

    limits = httpx.Limits(max_connections=1, max_keepalive_connections=1)
    headers = {"content-type": "application/json"}
    hard_stop = measure_until + HARD_STOP_AFTER_S
    measured = 0
    async with httpx.AsyncClient(limits=limits, timeout=30.0, trust_env=False) as client:  # never a proxy
        for i in range(MAX_REQUESTS_PER_CLIENT):
            started = time.perf_counter()
            if (started >= measure_until and measured > 0) or started >= hard_stop:
                break
            try:
                r = await client.post(url, content=bodies[(first + i) % len(bodies)], headers=headers)
                ok = r.status_code == 200
            except httpx.HTTPError:
                ok = False
            finished = time.perf_counter()
            if started >= measure_from:
                measured += 1
                out["finished"].append(finished)
                if ok:
                    out["latencies_s"].append(finished - started)
                else:
                    out["errors"].append(1)


async def _http_python_async(spec: dict[str, Any], bodies: list[bytes]) -> dict[str, Any]:
    measure_from = time.perf_counter() + spec["warmup_s"]
    measure_until = measure_from + spec["duration_s"]
    out: dict[str, list] = {"latencies_s": [], "errors": [], "finished": []}
    await asyncio.gather(
        *(
            _http_client(spec["url"], bodies, 7919 * c, measure_from, measure_until, out)
            for c in range(spec["concurrency"])
        )
    )
    # The measured interval ends with the last measured answer (later than measure_until only
    # by the requests still in flight then, or for a server slower than the window).
    elapsed = max(out["finished"], default=measure_until) - measure_from
    return {"latencies_s": out["latencies_s"], "errors": len(out["errors"]), "elapsed_s": max(elapsed, 1e-9)}


def http_python(spec: dict[str, Any], bodies: list[bytes]) -> dict[str, Any]:
    """Closed loop: `concurrency` clients in one asyncio process, each sending its next request
    once its answer is read. (Splitting them over two processes was slower on 2 shared cores.)"""
    raw = asyncio.run(_http_python_async(spec, bodies))
    latencies = raw["latencies_s"]
    return {
        "client": "python",
        "requests": len(latencies),
        "errors": raw["errors"],
        "requests_per_s": len(latencies) / raw["elapsed_s"],
        **latency_summary(latencies),
    }


# REST with wrk ------------------------------------------------------------------------------------

WRK_SCRIPT = r"""
-- Cycles through pre-built POST /v1/predict requests, one body per line of the file in args[1].
local requests, n = {}, 0
function init(args)
  for body in io.lines(args[1]) do
    n = n + 1
    requests[n] = wrk.format("POST", args[2], {["Content-Type"] = "application/json"}, body)
  end
  n_sent = math.random(n) - 1
end
function request()
  n_sent = n_sent % n + 1
  return requests[n_sent]
end
function done(summary, latency, _)
  local e = summary.errors
  io.write(string.format(
    'TRAJPRED_WRK {"requests": %d, "duration_us": %d, "p50_us": %d, "p99_us": %d, "mean_us": %.1f, ' ..
    '"max_us": %d, "connect": %d, "read": %d, "write": %d, "status": %d, "timeout": %d}\n',
    summary.requests, summary.duration, latency:percentile(50), latency:percentile(99), latency.mean,
    latency.max, e.connect, e.read, e.write, e.status, e.timeout))
end
"""


def wrk_available() -> bool:
    return shutil.which("wrk") is not None


def _run_wrk(url: str, script: Path, bodies_path: Path, concurrency: int, seconds: int) -> dict[str, Any]:
    threads = min(concurrency, os.cpu_count() or 1, 2)
    path = urlsplit(url).path
    command = ["wrk", f"-t{threads}", f"-c{concurrency}", f"-d{seconds}s", "--timeout", "30s", "-s", str(script)]
    done = subprocess.run(
        [*command, url, "--", str(bodies_path), path], capture_output=True, text=True, timeout=seconds + 60
    )
    for line in done.stdout.splitlines():
        if line.startswith("TRAJPRED_WRK "):
            return json.loads(line.removeprefix("TRAJPRED_WRK "))
    raise RuntimeError(f"wrk gave no result (exit {done.returncode}):\n{done.stdout}\n{done.stderr}")


def http_wrk(spec: dict[str, Any], bodies: list[bytes]) -> dict[str, Any]:
    """Closed loop with wrk: a separate warm-up run, then the measured run."""
    with tempfile.TemporaryDirectory(prefix="trajpred-wrk-") as tmp:
        script, bodies_path = Path(tmp) / "predict.lua", Path(tmp) / "bodies.jsonl"
        script.write_text(WRK_SCRIPT)
        bodies_path.write_bytes(b"\n".join(bodies) + b"\n")
        if spec["warmup_s"] > 0:  # wrk counts whole seconds
            _run_wrk(spec["url"], script, bodies_path, spec["concurrency"], max(1, math.ceil(spec["warmup_s"])))
        seconds = max(1, round(spec["duration_s"]))
        w = _run_wrk(spec["url"], script, bodies_path, spec["concurrency"], seconds)
        if w["requests"] < spec["concurrency"]:  # a server slower than the window: measure longer, once
            seconds = max(5, 4 * seconds)
            w = _run_wrk(spec["url"], script, bodies_path, spec["concurrency"], seconds)
    elapsed_s = w["duration_us"] / 1e6
    answered = w["requests"] - w["status"]
    errors = w["connect"] + w["read"] + w["write"] + w["status"] + w["timeout"]
    latency = answered > 0  # wrk reports zeros when nothing came back
    return {
        "client": "wrk",
        "requests": answered,
        "errors": errors,
        "requests_per_s": answered / elapsed_s,
        "p50_ms": w["p50_us"] / 1e3 if latency else None,
        "p99_ms": w["p99_us"] / 1e3 if latency else None,
        "mean_ms": w["mean_us"] / 1e3 if latency else None,
        "max_ms": w["max_us"] / 1e3 if latency else None,
    }


PROBE_PATIENCE_S = 20.0
"""How long the first, checked request of an HTTP scenario may be refused with 503 before the
scenario fails: a mixed scenario's streams start at the same time, and the service refuses REST
that waits behind their frames (docs/API.md, "Streams first")."""


def _probe(url: str, body: bytes):
    """The first request of an HTTP scenario, retried after each 503's Retry-After (within
    PROBE_PATIENCE_S); the last response."""
    import httpx

    give_up = time.monotonic() + PROBE_PATIENCE_S
    while True:
        r = httpx.post(url, content=body, headers={"content-type": "application/json"}, trust_env=False)
        if r.status_code != 503 or time.monotonic() > give_up:
            return r
        time.sleep(max(0.05, min(float(r.headers.get("retry-after", 1)), 1.0)))  # Retry-After 0: not a busy loop


def run_http(spec: dict[str, Any]) -> dict[str, Any]:
    """spec: url, client (wrk | python), concurrency, tracks_per_request, duration_s, warmup_s,
    markings, seed, world (optional: histories in world coordinates with their road)."""

    n = spec["tracks_per_request"]
    bodies = request_bodies(
        n, spec.get("bodies", 64 if n == 1 else 8), spec["markings"], spec["seed"], spec.get("world", False)
    )
    r = _probe(spec["url"], bodies[0])
    assert r.status_code == 200, f"{spec['url']}: {r.status_code} {r.text[:500]}"
    check_predict_answer(r.content, n)  # full answers, all three modes, before any timing
    result = http_wrk(spec, bodies) if spec["client"] == "wrk" else http_python(spec, bodies)
    result["tracks_per_request"] = n
    result["concurrency"] = spec["concurrency"]
    result["tracks_per_s"] = result["requests_per_s"] * n
    return result


# WebSocket streams --------------------------------------------------------------------------------


def _frame_time(message: bytes) -> float | None:
    """The `t` of a StreamAnswer ({"t": ..., ...}), None for anything else (an error)."""
    if not message.startswith(b'{"t":'):
        return None
    return float(message[5 : message.index(b",")])


def _skipped_time(message: bytes) -> float | None:
    """The `t` of a frame_skipped error (the service answered the frame without predicting it:
    past its deadline, or behind a newer frame), None for anything else."""
    if b'"frame_skipped"' not in message:
        return None
    error = json.loads(message).get("error") or {}
    return error.get("t") if error.get("code") == "frame_skipped" else None


def _check_stream_answer(message: bytes, n_tracks: int) -> None:
    answer = json.loads(message)
    assert not answer["warming_up"], f"still warming up: {answer['warming_up'][:5]}"
    check_predict_answer(
        json.dumps({k: v for k, v in answer.items() if k in ("predictions", "horizon_t")}).encode(), n_tracks
    )


class _StartLine:
    """Where the connections of one scenario wait for each other after filling their windows."""

    def __init__(self, parties: int):
        self.parties = parties
        self.arrived = 0
        self.go = asyncio.Event()
        self.start = 0.0  # loop clock, s: when the first measured frame is due

    async def arrive(self) -> float:
        self.arrived += 1
        if self.arrived == self.parties:
            self.start = asyncio.get_running_loop().time() + 0.2
            self.go.set()
        await self.go.wait()
        return self.start


async def _stream_connection(spec: dict[str, Any], index: int, start_line: _StartLine) -> dict[str, Any]:
    """One sensor's connection: fills the windows, then sends frames at rate_hz until the count
    is reached; returns per frame its due, sent and answered times (loop clock, s)."""
    from websockets.asyncio.client import connect
    from websockets.exceptions import WebSocketException

    loop = asyncio.get_running_loop()
    period = 1.0 / spec["rate_hz"]
    n_tracks = spec["tracks_per_connection"]
    traffic = StreamTraffic(n_tracks, spec["markings"], spec["seed"] * 100 + index, prefix=f"s{index}")
    warm_frames = HISTORY_STEPS - 1  # a track is predicted from its HISTORY_STEPS-th frame on
    n_frames = max(1, math.ceil((spec["warmup_s"] + spec["duration_s"]) * spec["rate_hz"]))
    # Frame k has sensor time k * DT_S whatever the send rate: the server only sees sensor time.
    frames = [traffic.frame(k * DT_S) for k in range(warm_frames + n_frames)]
    by_time = {round(k * DT_S, 3): k - warm_frames for k in range(warm_frames, warm_frames + n_frames)}
    sent: list[float | None] = [None] * n_frames
    answered: list[float | None] = [None] * n_frames
    skipped: list[bool] = [False] * n_frames
    problems: list[str] = []
    compression = "deflate" if spec.get("ws_compression", "deflate") == "deflate" else None
    async with connect(
        spec["url"], max_size=None, compression=compression, proxy=None, ping_interval=None, close_timeout=2
    ) as ws:
        for k in range(warm_frames):  # as fast as answered: nothing is predicted yet
            await ws.send(frames[k])
            answer = await asyncio.wait_for(ws.recv(decode=False), timeout=30.0)
            # A model of short histories predicts from the 10th frame on: one may be skipped here.
            assert _frame_time(answer) is not None or _skipped_time(answer) is not None, answer[:300]
        first_due = await start_line.arrive() + index * period / spec["connections"]  # sensors out of phase
        due = [first_due + m * period for m in range(n_frames)]
        all_answered = asyncio.Event()

        async def receive() -> None:
            try:
                for received in range(n_frames):  # answers come in frame order, one per frame
                    message = await ws.recv(decode=False)
                    now = loop.time()
                    t = _frame_time(message)
                    if t is None:
                        skipped_t = _skipped_time(message)
                        if skipped_t is not None:  # answered, not predicted
                            skipped[by_time[round(skipped_t, 3)]] = True
                            continue
                        problems.append(message[:300].decode(errors="replace"))  # an error: the frame is dropped
                        continue
                    m = by_time[round(t, 3)]
                    if received == 0:
                        _check_stream_answer(message, n_tracks)
                    answered[m] = now
            except WebSocketException as exc:
                problems.append(f"{type(exc).__name__}: {exc}")
            all_answered.set()

        receiver = asyncio.create_task(receive())
        try:
            for m in range(n_frames):
                await asyncio.sleep(max(0.0, due[m] - loop.time()))
                sent[m] = loop.time()
                await ws.send(frames[warm_frames + m])
        except WebSocketException as exc:
            problems.append(f"{type(exc).__name__}: {exc}")
        try:  # what has not come back grace_s after the last frame was due is dropped
            await asyncio.wait_for(all_answered.wait(), timeout=max(0.0, due[-1] + spec["grace_s"] - loop.time()))
        except TimeoutError:
            pass
        receiver.cancel()
        await asyncio.gather(receiver, return_exceptions=True)
    return {"due": due, "sent": sent, "answered": answered, "skipped": skipped, "problems": problems}


async def _stream_async(spec: dict[str, Any]) -> dict[str, Any]:
    connections = spec["connections"]
    start_line = _StartLine(connections)
    per_connection = await asyncio.wait_for(
        asyncio.gather(*(_stream_connection(spec, i, start_line) for i in range(connections))),
        timeout=120.0 + spec["warmup_s"] + spec["duration_s"] + spec["grace_s"],
    )
    period = 1.0 / spec["rate_hz"]
    measure_from = start_line.start + spec["warmup_s"]
    latencies, frames, late, dropped, skipped, on_time, problems = [], 0, 0, 0, 0, 0, []
    for c in per_connection:
        problems += c["problems"]
        for due, sent, answered, was_skipped in zip(c["due"], c["sent"], c["answered"], c["skipped"], strict=True):
            if due < measure_from - 1e-9:
                continue
            frames += 1
            if was_skipped:
                skipped += 1
                continue
            if answered is None or sent is None:
                dropped += 1
                continue
            latencies.append(answered - sent)
            if answered > due + period:  # after the next frame was due
                late += 1
            else:
                on_time += 1
    return {
        "connections": connections,
        "tracks_per_connection": spec["tracks_per_connection"],
        "rate_hz": spec["rate_hz"],
        "frames": frames,
        "answered": len(latencies),
        "late": late,
        "dropped": dropped,
        "skipped": skipped,
        "on_time_tracks_per_s": on_time * spec["tracks_per_connection"] / spec["duration_s"],
        "problems": problems[:5],
        **latency_summary(latencies),
    }


def run_stream(spec: dict[str, Any]) -> dict[str, Any]:
    """spec: url (ws://), connections, tracks_per_connection, rate_hz, duration_s, warmup_s,
    grace_s, markings, seed, ws_compression (deflate | none)."""
    return asyncio.run(_stream_async(spec))


# Entry point --------------------------------------------------------------------------------------


def run(spec: dict[str, Any]) -> dict[str, Any]:
    if spec["kind"] == "http":
        return run_http(spec)
    if spec["kind"] == "stream":
        return run_stream(spec)
    raise ValueError(f"unknown scenario kind {spec['kind']!r}")


def _parse_result(stdout: str) -> dict[str, Any]:
    for line in stdout.splitlines():
        if line.startswith(RESULT_PREFIX):
            return json.loads(line.removeprefix(RESULT_PREFIX))
    raise RuntimeError(f"load generator printed no result:\n{stdout[-2000:]}")


def run_in_subprocess(spec: dict[str, Any], timeout_s: float) -> dict[str, Any]:
    """Runs one scenario in a fresh load-generator process (not the caller's, not the server's)."""
    done = subprocess.run(
        [sys.executable, "-m", "benchmarks.load", "-"],
        input=json.dumps(spec),
        capture_output=True,
        text=True,
        timeout=timeout_s,
    )
    if done.returncode != 0:
        raise RuntimeError(f"load generator failed (exit {done.returncode}):\n{done.stderr[-4000:]}")
    return _parse_result(done.stdout)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print("usage: python -m benchmarks.load SPEC.json | -", file=sys.stderr)
        return 2
    spec = json.loads(sys.stdin.read() if argv[0] == "-" else Path(argv[0]).read_text())
    print(RESULT_PREFIX + json.dumps(run(spec)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
