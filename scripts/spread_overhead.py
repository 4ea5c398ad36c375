"""What the spreads add to a prediction: two services side by side, one on a model without spreads
and one on the same model with them (`trajpred spread`), answering the same requests in turn, so
that a machine whose load drifts (other jobs on the same cores) slows both alike.

    python scripts/spread_overhead.py --without model_store/dual_lstm/5 --with model_store/dual_lstm/6
        [--requests 3000] [--processes 1]

Requests: the bench's own bodies (benchmarks/load.py), single-track and 64-track, one closed-loop
client on one connection per service, alternating between the services and between which goes
first. A measurement, not a test: it prints p50 / p90 / p99 per model and kind, the ratio of the
p50s and of the per-track cost, and the answers' sizes.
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

KINDS = {"single track": 1, "64 tracks": 64}
"""Request kind -> tracks per request."""


def main(argv: list[str] | None = None) -> int:
    import httpx

    from app.core.manifest import load_manifest

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--without", type=Path, required=True, help="model directory without spreads")
    p.add_argument("--with", dest="with_", type=Path, required=True, help="the same model with spreads")
    p.add_argument("--requests", type=int, default=3000, help="requests of each kind per model (default 3,000)")
    p.add_argument("--processes", type=int, default=1, help="server processes of each service (default 1)")
    args = p.parse_args(argv)
    models = {"without spreads": args.without, "with spreads": args.with_}
    manifests = {name: load_manifest(path) for name, path in models.items()}
    if manifests["without spreads"].has_spread or not manifests["with spreads"].has_spread:
        raise SystemExit("--without must name a model without spreads and --with one with them")
    markings = list(manifests["without spreads"].road.markings)
    bodies = {kind: load.request_bodies(n, 64, markings, seed=1) for kind, n in KINDS.items()}
    latencies = {(name, kind): [] for name in models for kind in KINDS}
    sizes: dict[tuple[str, str], int] = {}
    headers = {"content-type": "application/json"}
    with tempfile.TemporaryDirectory(prefix="trajpred-spread-overhead-") as tmp:
        procs = {}
        for name, model_dir in models.items():
            port = server.free_port()
            command = server.service_command(model_dir, port, args.processes)
            log = Path(tmp) / f"{name.replace(' ', '_')}.log"
            procs[name] = server.ServerProcess(name, command, port, log, server.usable_cores())
            procs[name].start()
        try:
            for proc in procs.values():
                proc.wait_ready()
            with httpx.Client(trust_env=False, timeout=30.0) as client:

                def post(name: str, kind: str, i: int) -> float:
                    started = time.perf_counter()
                    r = client.post(procs[name].url + "/v1/predict", content=bodies[kind][i % 64], headers=headers)
                    elapsed = time.perf_counter() - started
                    assert r.status_code == 200, r.text
                    sizes[(name, kind)] = len(r.content)
                    return elapsed

                for i in range(200):  # warm-up
                    for name in models:
                        for kind in KINDS:
                            post(name, kind, i)
                names = list(models)
                for i in range(args.requests):
                    for kind in KINDS:
                        for name in names if i % 2 else names[::-1]:
                            latencies[(name, kind)].append(post(name, kind, i))
        finally:
            for proc in procs.values():
                proc.stop()
    print(f"POST /v1/predict, {args.requests:,} of each kind per model, alternating (httpx, one connection each)\n")
    print("| model | request | p50 (ms) | p90 (ms) | p99 (ms) | per track p50 (ms) | answer (bytes) |")
    print("|---|---|---:|---:|---:|---:|---:|")
    q = {key: np.percentile(np.array(v) * 1e3, [50, 90, 99]) for key, v in latencies.items()}
    for (name, kind), (p50, p90, p99) in q.items():
        per_track, size = p50 / KINDS[kind], sizes[(name, kind)]
        print(f"| {name} | {kind} | {p50:.3f} | {p90:.3f} | {p99:.3f} | {per_track:.3f} | {size:,} |")
    print()
    for kind in KINDS:
        ratio = q[("with spreads", kind)][0] / q[("without spreads", kind)][0]
        print(f"{kind}: with / without spreads p50 {ratio:.3f} ({100 * (ratio - 1):+.1f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
