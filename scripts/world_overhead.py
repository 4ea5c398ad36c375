"""What the world-coordinate conversion adds to a single-track POST /v1/predict, measured with the
two kinds of request alternating on one server, so that a machine whose load drifts (other jobs on
the same cores) slows both alike. `trajpred bench` measures the two scenarios one after the other
(its "single" and "single_world"); this is the paired check beside it.

    python scripts/world_overhead.py [--model-dir DIR] [--requests 4000]

The bodies are the bench's own (benchmarks/load.py: the same tracks, road-aligned, and wrapped onto
a curve of 750 m radius with their 129-point road); one closed-loop client on one connection.
A measurement, not a test: it prints p50 / p90 / p99 of each kind and their ratio.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import load, server  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    import httpx

    from app.core.manifest import load_manifest

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model-dir", type=Path, default=ROOT / "model_store" / "dual_lstm" / "4")
    p.add_argument("--requests", type=int, default=4000, help="requests of each kind (default 4,000)")
    args = p.parse_args(argv)
    markings = list(load_manifest(args.model_dir).road.markings)
    bodies = {
        "road-aligned": load.request_bodies(1, 64, markings, seed=1),
        "world": load.request_bodies(1, 64, markings, seed=1, world=True),
    }
    with tempfile.TemporaryDirectory(prefix="trajpred-overhead-") as tmp:
        port = server.free_port()
        command = server.service_command(args.model_dir, port)
        with server.ServerProcess("service", command, port, Path(tmp) / "serve.log", server.usable_cores()) as proc:
            proc.wait_ready()
            url = proc.url + "/v1/predict"
            latencies: dict[str, list[float]] = {kind: [] for kind in bodies}
            headers = {"content-type": "application/json"}
            with httpx.Client(trust_env=False, timeout=30.0) as client:
                for i in range(200):  # warm-up, both kinds
                    for kind in bodies:
                        assert client.post(url, content=bodies[kind][i % 64], headers=headers).status_code == 200
                for i in range(args.requests):
                    for kind in ("road-aligned", "world") if i % 2 else ("world", "road-aligned"):
                        started = time.perf_counter()
                        r = client.post(url, content=bodies[kind][i % 64], headers=headers)
                        latencies[kind].append(time.perf_counter() - started)
                        assert r.status_code == 200, r.text
    print(f"single-track POST /v1/predict, {args.requests:,} of each kind, alternating on one connection (httpx):\n")
    print("| request | p50 (ms) | p90 (ms) | p99 (ms) |")
    print("|---|---:|---:|---:|")
    q = {kind: np.percentile(np.array(v) * 1e3, [50, 90, 99]) for kind, v in latencies.items()}
    for kind, (p50, p90, p99) in q.items():
        print(f"| {kind} | {p50:.3f} | {p90:.3f} | {p99:.3f} |")
    ratio = q["world"][0] / q["road-aligned"][0]
    print(f"\nworld / road-aligned p50: {ratio:.3f} (+{1e3 * (q['world'][0] - q['road-aligned'][0]):.0f} µs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
