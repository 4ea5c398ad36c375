"""The --data recordings to the train / val / test windows that training and evaluation share.

Training and evaluation call `load_splits` with the same files, window config and split seed,
so evaluation sees exactly the vehicles training held out.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from training.data.labels import find_all_lane_changes
from training.data.readers import kind_descriptions, reader_for
from training.data.roads import road_named
from training.data.sources import expand, read_recordings
from training.data.windows import (
    WindowConfig,
    WindowSet,
    build_event_windows,
    build_windows,
    split_by_vehicle,
    split_like,
)

SPLIT_FRACTIONS = (0.7, 0.1, 0.2)


@dataclass
class Splits:
    """Stride windows and event windows (every 0.1 s before each crossing) per split."""

    windows: dict[str, WindowSet]
    event_windows: dict[str, WindowSet]
    recordings: list
    events: list


def load_splits(paths: list[str], road: str | None, config: WindowConfig, seed: int) -> Splits:
    """Reads the files, finds lane changes, cuts windows and splits them by vehicle."""
    recordings = read_recordings(paths, road_named(road) if road else None)
    events = find_all_lane_changes(recordings, config.labels)
    windows = build_windows(recordings, config, events)
    splits = split_by_vehicle(windows, SPLIT_FRACTIONS, seed)
    event_windows = split_like(build_event_windows(recordings, events, config), splits)
    return Splits(splits, event_windows, recordings, events)


def describe_data(paths: list[str]) -> dict:
    """What the files are, said plainly, by the readers that read them (training/data/readers.py):
    simulated by `trajpred synth`, real highD recordings, or brought by the user.

    An NGSIM file counts as simulated only if a synth_manifest.json beside it lists it. Several
    kinds together are "mixed", described by each kind's description, in the order of their names.
    """
    files = []
    for p in expand(paths):
        files.append({"file": Path(p).name, "kind": reader_for(p).kind(p)})
    kinds = {f["kind"] for f in files}
    descriptions = kind_descriptions()
    if len(kinds) == 1:
        kind = kinds.pop()
        description = descriptions[kind]
    else:
        kind = "mixed"
        description = "a mix of " + "; ".join(descriptions[k] for k in sorted(kinds))
    return {"kind": kind, "description": description, "files": files}
