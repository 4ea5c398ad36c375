"""`trajpred synth`: simulate the SUMO twin and write one NGSIM file per regime.

Three regimes: I-80's transitional and congested merge, and a free-flowing highD-like motorway
(training/synth/demand.py). They run in parallel processes (libsumo holds one simulation per
process; the short motorway runs after the transitional regime in its process). Vehicle ids are
renumbered to be unique across the files, in regime order. Beside the files goes
synth_manifest.json: seed, settings, SUMO version, per-file counts and the wall time.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # annotations only: importing this module must stay cheap
    from training.data.tracks import Recording
    from training.synth.demand import Regime
    from training.synth.simulate import RegimeResult

MANIFEST_NAME = "synth_manifest.json"


def configure(parser: argparse.ArgumentParser) -> None:
    """Declares the subcommand's options (argparse only: importing this module stays cheap)."""
    parser.add_argument("--out-dir", type=Path, required=True, help="directory for the NGSIM files and manifest")
    parser.add_argument(
        "--minutes-transitional", type=float, default=15.0, help="recorded minutes, like I-80 4:00-4:15 (0 skips)"
    )
    parser.add_argument(
        "--minutes-congested", type=float, default=30.0, help="recorded minutes, like I-80 5:00-5:30 (0 skips)"
    )
    parser.add_argument(
        "--minutes-motorway",
        type=float,
        default=60.0,
        # An hour, as long as the I-80 regimes together and about highD's 5 shared recordings (91
        # minutes), for a quarter of their simulation time: the motorway holds few vehicles.
        help="recorded minutes of the free-flowing highD-like motorway (0 skips)",
    )
    parser.add_argument("--seed", type=int, default=0, help="seeds SUMO, the driver population and the noise")
    parser.add_argument(
        "--noise-m", type=float, default=0.0, help="std (m) of Gaussian noise added to every x and y (0: none)"
    )
    parser.add_argument("--format", choices=("native", "csv"), default="native", help="NGSIM file layout")
    parser.add_argument(
        "--warmup-s",
        type=float,
        default=None,
        help="override every regime's unrecorded warm-up, s (default: each regime's own, 240 s; motorway 150 s)",
    )
    parser.add_argument("--jobs", type=int, default=2, help="parallel simulations (at most one per regime)")
    parser.add_argument(
        "--work-dir", type=Path, default=None, help="keep SUMO's inputs here (default: a temporary directory)"
    )


def _simulate_job(regime: Regime, regime_index: int, seed: int, work_dir: str, noise_m: float) -> RegimeResult:
    """Process-pool entry point: one regime in one fresh process."""
    from training.synth.simulate import simulate_regime

    return simulate_regime(regime, regime_index, seed, Path(work_dir), noise_m=noise_m)


def _write_job(recording: Recording, path: str, fmt: str) -> None:
    """Process-pool entry point: writes one NGSIM file."""
    from training.data.ngsim import write_ngsim

    write_ngsim(recording, path, fmt=fmt)


def file_name(regime_name: str, fmt: str, road: str = "i80") -> str:
    """Name of a regime's NGSIM file: 'i80' or 'motorway' in it lets the reader pick the road."""
    return f"sumo-{road}-{regime_name}.{'txt' if fmt == 'native' else 'csv'}"


def run(args: argparse.Namespace) -> int:
    """Simulates the regimes, writes their files and the manifest, prints a summary."""
    import dataclasses
    import json
    import multiprocessing
    import os
    import tempfile
    import time
    from concurrent.futures import ProcessPoolExecutor

    from training.synth import tools
    from training.synth.demand import congested, motorway, transitional
    from training.synth.simulate import LANE_CHANGE_DEBOUNCE_STEPS, SumoOptions

    t0 = time.perf_counter()
    # Each regime keeps its index (and so its seeds) whether or not the other one runs.
    regimes = [
        (i, r)
        for i, r in enumerate(
            (
                transitional(args.minutes_transitional),
                congested(args.minutes_congested),
                motorway(args.minutes_motorway),
            )
        )
        if r.minutes > 0
    ]
    # Expected failures are raised for app/cli.py's main to report as one line on stderr.
    if not regimes:
        raise SystemExit("nothing to simulate (every regime has 0 minutes)")
    if args.warmup_s is not None:
        regimes = [(i, dataclasses.replace(r, warmup_s=args.warmup_s)) for i, r in regimes]
    if args.noise_m < 0:
        raise SystemExit(f"--noise-m must be >= 0, got {args.noise_m}")
    for tool in ("netconvert", "sumo"):
        tools.sumo_tool(tool)  # MissingToolError now, rather than from each worker once it has started
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    with tempfile.TemporaryDirectory(prefix="trajpred-synth-") as tmp:
        work_root = Path(args.work_dir) if args.work_dir else Path(tmp)
        # 'spawn': each worker starts clean, with no libsumo state inherited from this process.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=max(1, min(args.jobs, len(regimes))), mp_context=context) as pool:
            futures = [
                pool.submit(_simulate_job, r, i, args.seed, str(work_root / r.name), args.noise_m) for i, r in regimes
            ]
            try:
                results = [f.result() for f in futures]
            except Exception as error:  # a SUMO or netconvert failure: one line, not a traceback
                raise SystemExit(f"simulation failed: {error}") from error

            # Unique ids across the files: each regime's ids (1..n) shift past the previous ones.
            offset = 0
            for result in results:
                for track in result.recording.tracks:
                    track.vehicle_id += offset
                ids = [t.vehicle_id for t in result.recording.tracks]
                result.stats["vehicle_ids"] = [min(ids), max(ids)] if ids else []
                offset = max(ids, default=offset)

            paths = [out_dir / file_name(r.regime.name, args.format, r.regime.road) for r in results]
            writes = [
                pool.submit(_write_job, r.recording, str(p), args.format) for r, p in zip(results, paths, strict=True)
            ]
            for w in writes:
                w.result()
    wall_s = time.perf_counter() - t0

    files = []
    for result, path in zip(results, paths, strict=True):
        stats = dict(result.stats)
        files.append({"file": path.name, **stats})
    manifest = {
        "generator": "trajpred synth (SUMO twin of I-80 and of a highD-like motorway)",
        "seed": args.seed,
        "format": args.format,
        "noise_m": args.noise_m,
        "sumo_version": results[0].stats["sumo_version"],
        "wall_time_s": round(wall_s, 1),
        "settings": {
            "regimes": [r.regime.as_dict() for r in results],
            "layout": {r.regime.name: r.layout.as_dict() for r in results},
            "sumo": dataclasses.asdict(SumoOptions()),
            "lane_change_model": "SL2015 (sublane)",
            "warmup": (
                "each regime is simulated for its warmup_s before the first recorded frame, so that the "
                "road has filled (and, congested, the queue has reached the segment); none of it is written"
            ),
            "lane_change_count": (
                f"per track, from Lane_ID changes; a lane must be held {LANE_CHANGE_DEBOUNCE_STEPS} steps "
                "to count; left = towards Lane_ID 1"
            ),
        },
        "files": files,
        "totals": {
            "vehicles": sum(f["vehicles"] for f in files),
            "lane_changes_left": sum(f["lane_changes_left"] for f in files),
            "lane_changes_right": sum(f["lane_changes_right"] for f in files),
        },
    }
    manifest_path = out_dir / MANIFEST_NAME
    temporary = manifest_path.with_name(f".{MANIFEST_NAME}.tmp")
    temporary.write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    os.replace(temporary, manifest_path)
    print(_summary(manifest, out_dir))
    return 0


def _summary(manifest: dict, out_dir: Path) -> str:
    """The one-screen report printed at the end."""
    lines = [
        f"trajpred synth: {manifest['sumo_version']}, seed {manifest['seed']}, noise {manifest['noise_m']} m, "
        f"{manifest['wall_time_s']:.1f} s wall",
        f"{'file':32} {'minutes':>7} {'vehicles':>8} {'rows':>9} {'LC left':>7} {'LC right':>8} "
        f"{'v mean':>7} {'sim s':>6}",
    ]
    for f in manifest["files"]:
        lines.append(
            f"{f['file']:32} {f['recorded_s'] / 60:7.1f} {f['vehicles']:8d} {f['samples']:9d} "
            f"{f['lane_changes_left']:7d} {f['lane_changes_right']:8d} {f['mean_speed_ms']:5.1f}m/s "
            f"{f['simulation_wall_s']:6.1f}"
        )
    t = manifest["totals"]
    lines.append(
        f"{'total':32} {'':7} {t['vehicles']:8d} {'':9} {t['lane_changes_left']:7d} {t['lane_changes_right']:8d}"
    )
    lines.append(f"written to {out_dir} (manifest: {MANIFEST_NAME})")
    return "\n".join(lines)
