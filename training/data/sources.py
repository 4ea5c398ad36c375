"""What `--data` names: NGSIM files and highD recordings, read into Recordings.

A path on the command line is one of:

- an NGSIM file (native or CSV, training/data/ngsim.py): one Recording on its road;
- a highD recording (training/data/highd.py), named by any of its three files
  (`01_tracks.csv.gz`, `01_tracksMeta.csv`, ...) or by its prefix `DIR/01`: one Recording per
  driving direction, each on a road of its own;
- a directory holding highD recordings (`../shared/data/highd`): every recording in it, in
  order of their numbers.

Anything else is an NGSIM file, and the NGSIM reader says what is wrong with it.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from training.data.tracks import Recording, Road

DATA_HELP = "NGSIM trajectory files, highD recordings (DIR/NN or one of its files) or directories of them"


def add_data_option(parser: argparse.ArgumentParser) -> None:
    """The --data option of every subcommand that reads recordings (this module imports cheaply)."""
    parser.add_argument("--data", nargs="+", required=True, metavar="PATH", help=DATA_HELP)


def expand(paths: list[str]) -> list[str]:
    """The --data paths with every directory of highD recordings replaced by its recordings'
    prefixes (sorted); a directory with none is an error naming it."""
    from training.data.highd import recording_prefixes

    out: list[str] = []
    for path in paths:
        if Path(path).is_dir():
            found = recording_prefixes(path)
            if not found:
                raise ValueError(f"{path}: a directory, but it holds no highD recording (NN_tracks.csv[.gz])")
            out.extend(found)
        else:
            out.append(os.fspath(path))
    return out


def read_recordings(paths: list[str], road: Road | None = None) -> list[Recording]:
    """Every Recording the paths name, in their order (highD: upper direction, then lower).

    road: forced road for NGSIM files (None: from each file's name); highD recordings always
    carry their own markings, so a forced road is an error for them rather than silently ignored.
    """
    from training.data.highd import is_highd, read_highd
    from training.data.ngsim import read_ngsim

    recordings: list[Recording] = []
    for path in expand(paths):
        if is_highd(path):
            if road is not None:
                raise ValueError(f"{path}: a highD recording carries its own lane markings; drop --road")
            recordings.extend(read_highd(path))
        else:
            recordings.append(read_ngsim(path, road))
    return recordings
