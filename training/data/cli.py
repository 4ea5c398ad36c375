"""`trajpred dataset`: NGSIM files -> labelled, split windows and their statistics.

Writes into --out, each file atomically (temporary file, then os.replace):
  windows_{train,val,test}.npz        stride windows (WindowSet.save), split by vehicle
  event_windows_{train,val,test}.npz  windows at every step of the 5 s before each crossing, same
                                      vehicles per split, for the anticipation metric
  events.json                         the lane changes; event_id in the windows indexes this list
  stats.json                          dataset_statistics(), written last: its presence means the
                                      directory is complete
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from training.data.files import write_atomic
from training.data.sources import add_data_option


def configure(parser: argparse.ArgumentParser) -> None:
    """Declares the subcommand's options (argparse only: importing this module is cheap)."""
    add_data_option(parser)
    parser.add_argument("--road", default=None, help="i80 or us101 (default: guessed from each file's name)")
    parser.add_argument(
        "--anticipation-s",
        type=float,
        default=3.0,
        help="a window ending this many seconds or less before a lane-marking crossing carries the change",
    )
    parser.add_argument("--stride-steps", type=int, default=10, help="steps between windows (10 = 1 s)")
    parser.add_argument(
        "--fractions",
        type=float,
        nargs=3,
        default=(0.7, 0.1, 0.2),
        metavar=("TRAIN", "VAL", "TEST"),
        help="vehicle fractions of the splits",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the split by vehicle")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="output directory")


def run(args: argparse.Namespace) -> int:
    """Reads, labels, windows, splits and saves; prints the statistics. Returns the exit code."""
    from dataclasses import asdict

    from app.core.contract import INTENTIONS
    from training.data.labels import find_all_lane_changes
    from training.data.roads import road_named
    from training.data.sources import read_recordings
    from training.data.stats import dataset_statistics, format_statistics
    from training.data.windows import (
        WindowConfig,
        build_event_windows,
        build_windows,
        split_by_vehicle,
        split_like,
    )

    try:
        config = WindowConfig(stride_steps=args.stride_steps, anticipation_s=args.anticipation_s)
        road = road_named(args.road) if args.road else None  # None: the reader picks by file name
        recordings = read_recordings(args.data, road=road)
        events = find_all_lane_changes(recordings, config.labels)
        windows = build_windows(recordings, config, events)
        splits = split_by_vehicle(windows, fractions=args.fractions, seed=args.seed)
        event_splits = split_like(build_event_windows(recordings, events, config), splits)
    except (OSError, ValueError) as exc:  # the reader's and the road's errors name file and cause
        print(f"trajpred dataset: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    for name, part in splits.items():
        part.meta.update(split=name, seed=args.seed, fractions=list(args.fractions))
        part.save(out / f"windows_{name}.npz")
    for name, part in event_splits.items():
        part.meta.update(split=name, seed=args.seed, fractions=list(args.fractions))
        part.save(out / f"event_windows_{name}.npz")
    event_rows = []
    for i, e in enumerate(events):
        first_frame = recordings[e.recording_index].tracks[e.track_index].first_frame
        event_rows.append(
            {
                "event_id": i,
                **asdict(e),
                "direction_name": INTENTIONS[e.direction],
                "crossing_frame": first_frame + e.crossing_index,
            }
        )
    write_atomic(out / "events.json", json.dumps(event_rows, indent=1) + "\n")
    stats = dataset_statistics(recordings, splits, events)
    stats["event_windows"] = {name: len(part) for name, part in event_splits.items()}
    stats["config"] = {**asdict(config), "seed": args.seed, "fractions": list(args.fractions)}
    write_atomic(out / "stats.json", json.dumps(stats, indent=2) + "\n")
    print(format_statistics(stats))
    print(f"written to {out}")
    return 0
