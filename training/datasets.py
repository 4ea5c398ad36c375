"""NGSIM files to the train / val / test windows that training and evaluation share.

Training and evaluation call `load_splits` with the same files, window config and split seed,
so evaluation sees exactly the vehicles training held out.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from training.data.labels import find_all_lane_changes
from training.data.roads import road_named
from training.data.sources import read_recordings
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


HIGHD_DESCRIPTION = (
    "real highD recordings (German motorways filmed from a drone; ika, RWTH Aachen University; "
    "licensed for non-commercial research only)"
)


def describe_data(paths: list[str]) -> dict:
    """What the files are, said plainly: simulated by `trajpred synth`, real highD recordings, or
    brought by the user.

    A file counts as simulated only if a synth_manifest.json beside it lists it; a highD recording
    is one the highD reader recognises (training/data/sources.py).
    """
    from training.data.highd import is_highd
    from training.data.sources import expand

    files = []
    for p in expand(paths):
        path = Path(p)
        if is_highd(p):
            files.append({"file": path.name, "kind": "highd"})
            continue
        synth = path.parent / "synth_manifest.json"
        is_sim = False
        if synth.is_file():
            try:
                info = json.loads(synth.read_text())
                listed = {Path(f.get("file", f) if isinstance(f, dict) else f).name for f in info.get("files", [])}
                is_sim = path.name in listed
            except (ValueError, AttributeError):
                is_sim = False
        files.append({"file": path.name, "kind": "simulated" if is_sim else "user_supplied"})
    kinds = {f["kind"] for f in files}
    descriptions = {
        "simulated": (
            "simulated data: the SUMO twin of I-80 made by `trajpred synth` (a SUMO simulation written "
            "in the NGSIM format), not real NGSIM recordings"
        ),
        "highd": HIGHD_DESCRIPTION,
        "user_supplied": "user-supplied NGSIM-format files (origin not verified by trajpred)",
    }
    if len(kinds) == 1:
        kind = kinds.pop()
        description = descriptions[kind]
    else:
        kind = "mixed"
        description = "a mix of " + "; ".join(descriptions[k] for k in sorted(kinds))
    return {"kind": kind, "description": description, "files": files}
