"""What `--data` names, read into Recordings by the readers of training/data/readers.py.

A path on the command line is one of:

- a file, or a name for a recording's files, that a reader claims (a highD recording by any of
  its three files or its prefix `DIR/01`): read by that reader, into one Recording per road it
  covers (NGSIM: one; highD: one per driving direction, each on a road of its own);
- a directory: every recording a reader finds in it (highD: in order of their numbers);
- anything else: read by the fallback, the NGSIM reader, which says what is wrong with it.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from training.data.readers import READERS, Reader, reader_for, recordings_in
from training.data.tracks import Recording, Road

DATA_HELP = ", ".join(reader.help for reader in READERS) + " or directories of them"


def add_data_option(parser: argparse.ArgumentParser) -> None:
    """The --data option of every subcommand that reads recordings (this module imports cheaply)."""
    parser.add_argument("--data", nargs="+", required=True, metavar="PATH", help=DATA_HELP)


def expand(paths: list[str]) -> list[str]:
    """The --data paths with every directory replaced by the recordings in it (readers.recordings_in);
    a directory with none is an error naming it."""
    out: list[str] = []
    for path in paths:
        if Path(path).is_dir():
            out.extend(recordings_in(os.fspath(path)))
        else:
            out.append(os.fspath(path))
    return out


def read_with_readers(paths: list[str], road: Road | None = None) -> list[tuple[Recording, Reader]]:
    """Every Recording the paths name, in their order (highD: upper direction, then lower), each
    with the reader that read it.

    road: forced road for formats without markings of their own (NGSIM; None: from each file's
    name); for a format that carries its own (highD) a forced road is an error rather than silently
    ignored.
    """
    found: list[tuple[Recording, Reader]] = []
    for path in expand(paths):
        reader = reader_for(path)
        found.extend((recording, reader) for recording in reader.recordings(path, road))
    return found


def read_recordings(paths: list[str], road: Road | None = None) -> list[Recording]:
    """Every Recording the paths name, in their order (read_with_readers without the readers)."""
    return [recording for recording, _ in read_with_readers(paths, road)]
