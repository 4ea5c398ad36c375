"""highD recordings: read one into a Recording per driving direction, at the contract's 10 Hz.

A recording NN is three CSV files side by side, each plain (`.csv`) or gzipped (`.csv.gz`):
`NN_recordingMeta` (one row: frameRate, upperLaneMarkings, lowerLaneMarkings, ...),
`NN_tracksMeta` (one row per track: id, class, drivingDirection, ...) and `NN_tracks` (one row per
track and frame, each track's rows contiguous, frames consecutive). Columns are found by name in
each header (any case, any order, extra columns ignored), so the original 25-column tracks files
and the 10-column shared copy (../shared/data/highd/README.md) read alike.

In the files (image frame): metres, x to the right of the drone image, y pointing down; x, y the
top-left corner of the bounding box, width its extent along x (the vehicle's length), height its
extent along y (the vehicle's width). drivingDirection 1 is the upper carriageway, driving towards
-x; 2 the lower one, towards +x. Lane markings are image y, sorted downwards.

In a Track (the contract's road-aligned frame, one frame per direction): the box centre
(x + width/2, y + height/2), with

- x lateral, growing to the right of the direction of travel, 0 at the carriageway's leftmost
  marking (the one next to the median). Lower carriageway: x = y_centre - lower[0], markings
  lower - lower[0]. Upper carriageway, whose right is towards smaller image y (its trucks keep to
  highD lane 2, the smallest y): x = upper[-1] - y_centre, markings upper[-1] - upper reversed.
- y longitudinal, growing in the direction of travel. Lower: y = x_centre. Upper: y = X_REF -
  x_centre, where X_REF is the largest x + width in the tracks file (the far end of the farthest
  box), so that the upper carriageway's y are positive.
- lane_id: highD's laneId renumbered 1 = leftmost lane in the direction of travel (0 when it names
  no lane of the track's carriageway, e.g. the median), taken from the nearest source sample; from
  the lateral position and the markings when the file has no laneId column.
- v_class 1 motorcycle, 2 car, 3 truck (from the class column); length_m = width.

Checked on the shared copy (tests/training/test_highd.py): in both directions trucks have the
largest x (mostly the rightmost lane), and y grows along every track but two in the congested
recording 26, which roll backwards for a while in the files themselves (496, 1407).

Timing: source frame f is at f / frameRate s, Track frame k at k * DT_S (0.1 s). Each track is
sampled at the 0.1 s grid points inside its own span [first frame, last frame] (no extrapolation);
first_frame is the first grid point at or after its first source frame.

- frameRate <= 10 Hz (the shared copy: 5 Hz): cubic Hermite interpolation of the centre between
  the source samples, with xVelocity / yVelocity as tangents. Without those columns the tangents are
  finite differences of the positions (central inside, second-order one-sided at the ends): the
  same C1 Hermite scheme, with slopes estimated instead of recorded.
- frameRate > 10 Hz (the originals: 25 Hz): anti-aliased. Positions and velocities are first
  low-passed over the source samples by a symmetric FIR, a Hann-windowed sinc with cutoff
  resample.LOW_PASS_CUTOFF_HZ and half-length LOW_PASS_HALF_WIDTH_S (21 taps at 25 Hz: gain 0.9999 at
  0.5 Hz, 0.99 at 1 Hz, below 0.007 from 5 Hz up, so nothing that would alias at 10 Hz survives).
  Past a track's ends the samples are continued by the least-squares line through its last 0.4 s,
  exact for constant speed; so within 0.4 s of an end the filter is only nearly right: at the end
  sample itself about 8 mm off per m/s^2 of acceleration, and a 10 Hz component damped to 15 %
  there (below 0.7 % from 0.4 s inside). Then Hermite interpolation as above, at the source
  spacing.

A track with fewer than MIN_TRACK_STEPS grid points is dropped.

Errors are HighdFormatError, '<path>:<line>: <problem>', the problem naming the column where one is
at fault; line 0 means the file as a whole (missing, not gzip). Nothing is returned until all three
files have been checked, so a bad recording is never half read.

Speed: a tracks file has hundreds of thousands of rows, too many for Python to parse one by one,
so numpy's C reader (np.loadtxt) parses the table in one call; only when that fails does a scan
run, chunk by chunk as in training/data/ngsim.py, to name the bad line: a good file pays nothing
for the error reporting. Resampling is vectorised over all tracks at once for the same reason.
What a value must be is training/data/checks.py's, shared with the NGSIM reader.
How long reading takes: docs/PERFORMANCE.md, "Reading the data".
"""

from __future__ import annotations

import codecs
import gzip
import logging
import os
import re
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.core.contract import DT_S
from app.core.road import RoadGeometryError, current_lane, validate_markings
from training.data.checks import Rule, broken, first_broken, not_a_number
from training.data.resample import grid, hermite, low_pass, low_pass_kernel, slopes
from training.data.tracks import MIN_TRACK_STEPS, Recording, Road, Track

logger = logging.getLogger(__name__)

FILE_KINDS: tuple[str, ...] = ("recordingMeta", "tracksMeta", "tracks")
"""The three files of a recording NN: NN_<kind>.csv or NN_<kind>.csv.gz."""

DIRECTIONS: dict[int, str] = {1: "upper", 2: "lower"}
"""highD drivingDirection -> carriageway; Recordings come in this order."""

CLASSES: dict[str, int] = {"motorcycle": 1, "car": 2, "truck": 3}
"""highD class (any case) -> NGSIM v_class. highD itself has only Car and Truck."""


_TRACKS_COLUMNS = ("frame", "id", "x", "y", "width", "height")
_TRACKS_OPTIONAL = ("xVelocity", "yVelocity", "laneId")
_TRACKS_META_COLUMNS = ("id", "class", "drivingDirection")
_TRACKS_META_OPTIONAL = ("width", "numFrames")
_RECORDING_META_COLUMNS = ("frameRate", "upperLaneMarkings", "lowerLaneMarkings")
_RECORDING_META_OPTIONAL = ("id",)

# What each numeric value of the tracks file must be.
_TRACKS_RULES: dict[str, Rule] = {
    "frame": Rule.NON_NEGATIVE_INT,
    "id": Rule.NON_NEGATIVE_INT,
    "x": Rule.FINITE,
    "y": Rule.FINITE,
    "width": Rule.POSITIVE,
    "height": Rule.POSITIVE,
    "xVelocity": Rule.FINITE,
    "yVelocity": Rule.FINITE,
    "laneId": Rule.NON_NEGATIVE_INT,
}


_FILE_NAME = re.compile(r"^(\d+)_(recordingMeta|tracksMeta|tracks)\.csv(\.gz)?$", re.ASCII)
_TRACKS_NAME = re.compile(r"^(\d+)_tracks\.csv(\.gz)?$", re.ASCII)
_PREFIX_NAME = re.compile(r"^\d+$", re.ASCII)


class HighdFormatError(ValueError):
    """A recording that is not valid highD; the message is '<path>:<line>: <what is wrong>'.

    line 0: the file as a whole (missing, not gzip). column: the column at fault, if one is.
    """

    def __init__(self, path: str | os.PathLike, line: int, problem: str, column: str | None = None):
        self.path = os.fspath(path)
        self.line = line
        self.problem = problem
        self.column = column
        super().__init__(f"{self.path}:{line}: {problem}")


@dataclass(frozen=True)
class _Text:
    """One file's decoded text and its lines (lines[i] is physical line i + 1)."""

    path: Path
    text: str
    lines: list[str]


@dataclass(frozen=True)
class _Header:
    """A file's header: how many columns it has and where the used ones are."""

    n_columns: int
    columns: dict[str, int]  # canonical name -> column index, for the columns present


@dataclass(frozen=True)
class _RecordingMeta:
    frame_rate: float  # Hz
    upper: np.ndarray  # (U,) image y, m, sorted
    lower: np.ndarray  # (L,) image y, m, sorted
    recording_id: int | None


@dataclass(frozen=True)
class _TracksMeta:
    """Per track id, in file order: (N,) arrays."""

    ids: np.ndarray  # int64
    lines: np.ndarray  # int64, line of each id's row
    v_class: np.ndarray  # int64
    direction: np.ndarray  # int64, 1 or 2
    width: np.ndarray | None  # float64, m
    num_frames: np.ndarray | None  # int64


@dataclass
class _TracksTable:
    """The used columns of the tracks file, one entry per data row in file order."""

    path: Path
    values: dict[str, np.ndarray]  # canonical name -> (N,) float64
    line_numbers: np.ndarray | None  # (N,) physical line of each row; None: row r is on line r + 2

    def line_of(self, row: int) -> int:
        return int(self.line_numbers[row]) if self.line_numbers is not None else row + 2


class _NotFast(Exception):
    """The bulk parser cannot vouch for its result; the scan decides."""


# ----------------------------------------------------------------------------------------------
# Finding recordings


def recording_prefixes(directory: str | os.PathLike) -> list[str]:
    """The prefixes DIR/NN of every recording in directory (with an NN_tracks.csv[.gz]), by NN."""
    numbers = set()
    for name in os.listdir(directory):
        match = _TRACKS_NAME.match(name)
        if match:
            numbers.add(match.group(1))
    return [os.path.join(os.fspath(directory), nn) for nn in sorted(numbers, key=lambda nn: (int(nn), nn))]


def is_highd(path: str | os.PathLike) -> bool:
    """True when path names one of a recording's files or a prefix DIR/NN whose files exist."""
    name = os.path.basename(os.fspath(path))
    if _FILE_NAME.match(name):
        return True
    if not _PREFIX_NAME.match(name):
        return False
    return any(os.path.isfile(f"{os.fspath(path)}_{kind}.csv{gz}") for kind in FILE_KINDS for gz in ("", ".gz"))


def _prefix_of(path: str | os.PathLike) -> str:
    """DIR/NN for a recording's file or its prefix."""
    path = os.fspath(path)
    directory, name = os.path.split(path)
    match = _FILE_NAME.match(name)
    if match:
        return os.path.join(directory, match.group(1))
    if _PREFIX_NAME.match(name):
        return path
    raise HighdFormatError(
        path, 0, "not a highD recording: expected DIR/NN or one of DIR/NN_{tracks,tracksMeta,recordingMeta}.csv[.gz]"
    )


def _locate(prefix: str) -> dict[str, Path]:
    """The file of each kind, plain or gzipped; HighdFormatError if one is missing or doubled."""
    nn = os.path.basename(prefix)
    files: dict[str, Path] = {}
    for kind in FILE_KINDS:
        found = [Path(f"{prefix}_{kind}.csv{gz}") for gz in ("", ".gz") if os.path.isfile(f"{prefix}_{kind}.csv{gz}")]
        if not found:
            problem = f"missing file: the recording has no {nn}_{kind}.csv or {nn}_{kind}.csv.gz"
            raise HighdFormatError(f"{prefix}_{kind}.csv", 0, problem)
        if len(found) == 2:
            # Either could be stale; reading one silently could train on the wrong data.
            raise HighdFormatError(found[0], 0, f"both {found[0].name} and {found[1].name} exist; remove one")
        files[kind] = found[0]
    return files


# ----------------------------------------------------------------------------------------------
# Reading


def read_highd(path: str | os.PathLike) -> list[Recording]:
    """Reads a recording (named by a file of it or its prefix DIR/NN): one Recording per direction."""
    prefix = _prefix_of(path)
    files = _locate(prefix)
    meta = _read_recording_meta(files["recordingMeta"])
    tracks_meta = _read_tracks_meta(files["tracksMeta"])
    table = _read_tracks(files["tracks"])
    starts, counts, meta_index = _check_tracks(table, tracks_meta)

    nn = os.path.basename(prefix)
    if meta.recording_id is not None and meta.recording_id != int(nn):
        logger.warning("%s: id is %d, the file name says %s", files["recordingMeta"], meta.recording_id, nn)
    recordings = _build(prefix, nn, meta, tracks_meta, table, starts, counts, meta_index)
    logger.info(
        "read %s: %d rows at %g Hz, %s",
        prefix,
        len(table.values["id"]),
        meta.frame_rate,
        ", ".join(f"{len(r.tracks)} tracks on {r.road.name}" for r in recordings),
    )
    return recordings


def _load(path: Path) -> _Text:
    """The file's text (gunzipped if .gz), checked to start with a header line."""
    data = path.read_bytes()
    if path.name.endswith(".gz"):
        try:
            data = gzip.decompress(data)
        except (OSError, EOFError, zlib.error) as e:
            raise HighdFormatError(path, 0, f"not a readable gzip file ({e})") from None
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8) :]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise HighdFormatError(path, data.count(b"\n", 0, e.start) + 1, "not UTF-8 text") from None
    del data
    if "\r" in text:
        text = text.replace("\r", "")
    lines = text.split("\n")
    if not lines[0].strip():
        raise HighdFormatError(path, 1, "no header row (highD files start with one)")
    return _Text(path, text, lines)


def _header(f: _Text, required: tuple[str, ...], optional: tuple[str, ...]) -> _Header:
    """Finds the used columns by name (any case); HighdFormatError if a required one is missing."""
    fields = [name.strip().strip('"').strip() for name in f.lines[0].split(",")]
    canonical = {name.lower(): name for name in required + optional}
    columns: dict[str, int] = {}
    for i, field in enumerate(fields):
        name = canonical.get(field.lower())
        if name is None:
            continue
        if name in columns:
            where = f"columns {columns[name] + 1} and {i + 1}"
            raise HighdFormatError(f.path, 1, f"column {name} appears twice in the header ({where})", name)
        columns[name] = i
    for name in required:
        if name not in columns:
            raise HighdFormatError(f.path, 1, f"header has no {name} column", name)
    return _Header(len(fields), columns)


def _rows(f: _Text, header: _Header) -> list[tuple[int, list[str]]]:
    """(line number, fields) of each non-blank data row of a small file, column count checked."""
    rows = []
    for number, line in enumerate(f.lines[1:], start=2):
        if not line.strip():
            continue
        fields = [field.strip() for field in line.split(",")]
        if len(fields) != header.n_columns:
            problem = f"expected {header.n_columns} columns (as in the header), got {len(fields)}"
            raise HighdFormatError(f.path, number, problem)
        rows.append((number, fields))
    if not rows:
        raise HighdFormatError(f.path, 1, "header row but no data rows")
    return rows


def _number(path: Path, line: int, column: str, token: str, rule: Rule) -> float:
    """token as a float obeying rule, or HighdFormatError naming line and column."""
    try:
        value = float(token)
    except ValueError:
        raise HighdFormatError(path, line, not_a_number(column, token), column) from None
    if not rule.holds_for(value):
        raise HighdFormatError(path, line, broken(column, rule, token), column)
    return value


def _read_recording_meta(path: Path) -> _RecordingMeta:
    """frameRate and both carriageways' markings from the one data row of NN_recordingMeta."""
    f = _load(path)
    header = _header(f, _RECORDING_META_COLUMNS, _RECORDING_META_OPTIONAL)
    rows = _rows(f, header)
    if len(rows) > 1:
        raise HighdFormatError(path, rows[1][0], f"expected one data row, got {len(rows)}")
    line, fields = rows[0]
    cell = {name: fields[i] for name, i in header.columns.items()}
    frame_rate = _number(path, line, "frameRate", cell["frameRate"], Rule.POSITIVE)
    recording_id = None
    if "id" in cell:
        recording_id = int(_number(path, line, "id", cell["id"], Rule.NON_NEGATIVE_INT))
    upper = _markings(path, line, "upperLaneMarkings", cell["upperLaneMarkings"])
    lower = _markings(path, line, "lowerLaneMarkings", cell["lowerLaneMarkings"])
    if upper[-1] >= lower[0]:
        # laneId counts markings of both lists from the top of the image, so the upper ones come first.
        problem = (
            f"lowerLaneMarkings must lie below (at larger y than) upperLaneMarkings: "
            f"lower starts at {lower[0]:g}, upper ends at {upper[-1]:g}"
        )
        raise HighdFormatError(path, line, problem, "lowerLaneMarkings")
    return _RecordingMeta(frame_rate, upper, lower, recording_id)


def _markings(path: Path, line: int, column: str, token: str) -> np.ndarray:
    """A ';'-separated marking list (image y, m) as a sorted (M,) array, M >= 2."""
    values = [_number(path, line, column, part.strip(), Rule.FINITE) for part in token.split(";") if part.strip()]
    try:
        return validate_markings(values)
    except RoadGeometryError as e:
        raise HighdFormatError(path, line, f"{column}: {e}", column) from None


def _read_tracks_meta(path: Path) -> _TracksMeta:
    """Class, direction (and width, numFrames if present) of every track id."""
    f = _load(path)
    header = _header(f, _TRACKS_META_COLUMNS, _TRACKS_META_OPTIONAL)
    rows = _rows(f, header)
    ids, lines, v_class, direction, width, num_frames = [], [], [], [], [], []
    seen: dict[int, int] = {}
    for line, fields in rows:
        cell = {name: fields[i] for name, i in header.columns.items()}
        vid = int(_number(path, line, "id", cell["id"], Rule.NON_NEGATIVE_INT))
        if vid in seen:
            raise HighdFormatError(path, line, f"id {vid} appears twice (first on line {seen[vid]})", "id")
        seen[vid] = line
        name = cell["class"]
        if name.lower() not in CLASSES:
            known = ", ".join(c.capitalize() for c in CLASSES)
            raise HighdFormatError(path, line, f"class must be one of {known}, got {name[:40]!r}", "class")
        token = cell["drivingDirection"]
        if token not in ("1", "2"):
            problem = f"drivingDirection must be 1 (upper) or 2 (lower), got {token[:40]!r}"
            raise HighdFormatError(path, line, problem, "drivingDirection")
        ids.append(vid)
        lines.append(line)
        v_class.append(CLASSES[name.lower()])
        direction.append(int(token))
        if "width" in header.columns:
            width.append(_number(path, line, "width", cell["width"], Rule.POSITIVE))
        if "numFrames" in header.columns:
            num_frames.append(int(_number(path, line, "numFrames", cell["numFrames"], Rule.NON_NEGATIVE_INT)))
    return _TracksMeta(
        ids=np.asarray(ids, np.int64),
        lines=np.asarray(lines, np.int64),
        v_class=np.asarray(v_class, np.int64),
        direction=np.asarray(direction, np.int64),
        width=np.asarray(width, np.float64) if "width" in header.columns else None,
        num_frames=np.asarray(num_frames, np.int64) if "numFrames" in header.columns else None,
    )


def _read_tracks(path: Path) -> _TracksTable:
    """The used columns of NN_tracks, every value checked against _TRACKS_RULES."""
    f = _load(path)
    header = _header(f, _TRACKS_COLUMNS, _TRACKS_OPTIONAL)
    names = list(header.columns)
    try:
        table = _tracks_fast(f, header, names)
    except (ValueError, _NotFast):
        # Wrong column count, a non-number, a blank line: the scan names the line, or returns the
        # table if it finds nothing wrong.
        table = _tracks_scan(f, header, names)
    if table.values["id"].size == 0:
        raise HighdFormatError(path, 1, "header row but no data rows")

    first = first_broken(table.values, _TRACKS_RULES)
    if first is not None:
        row, name = first
        problem = broken(name, _TRACKS_RULES[name], float(table.values[name][row]))
        raise HighdFormatError(path, table.line_of(row), problem, name)
    return table


def _tracks_fast(f: _Text, header: _Header, names: list[str]) -> _TracksTable:
    """Every row through one np.loadtxt call; raises ValueError or _NotFast when it cannot vouch."""
    data = f.lines[1:]
    if data and data[-1] == "":
        data = data[:-1]  # the final newline
    if "\n\n" in f.text.rstrip("\n"):
        raise _NotFast  # blank lines inside: rows and lines no longer match one to one
    if not data:
        return _TracksTable(f.path, {n: np.zeros(0) for n in names}, None)
    usecols = [header.columns[n] for n in names]
    table = np.loadtxt(data, delimiter=",", usecols=usecols, ndmin=2, comments=None, dtype=np.float64)
    # np.loadtxt with usecols ignores extra fields and skips blank lines; the commas tell.
    if table.shape[0] != len(data) or f.text.count(",") != (header.n_columns - 1) * (len(data) + 1):
        raise _NotFast
    return _TracksTable(f.path, {n: table[:, k] for k, n in enumerate(names)}, None)


_SCAN_CHUNK_LINES = 20_000
"""The scan hands np.loadtxt this many lines at a time and reads line by line only a chunk it
rejects, so a bad line near the end of a large file costs the Python parse of one chunk, not of
every line before it."""


def _tracks_scan(f: _Text, header: _Header, names: list[str]) -> _TracksTable:
    """Parses chunk by chunk; raises HighdFormatError at the first line that is wrong."""
    usecols = [header.columns[n] for n in names]
    tables, numbers = [], []
    for start in range(1, len(f.lines), _SCAN_CHUNK_LINES):
        chunk = f.lines[start : start + _SCAN_CHUNK_LINES]
        lines = [start + 1 + i for i, line in enumerate(chunk) if line.strip()]
        try:
            table = np.loadtxt(chunk, delimiter=",", usecols=usecols, ndmin=2, comments=None, dtype=np.float64)
            if table.shape[0] != len(lines) or sum(line.count(",") for line in chunk) != (header.n_columns - 1) * len(
                lines
            ):
                raise _NotFast
        except (ValueError, _NotFast):
            table = _chunk_by_line(f.path, chunk, start + 1, header, names)
        tables.append(table)
        numbers.append(np.asarray(lines, np.int64))
    table = np.concatenate(tables) if tables else np.zeros((0, len(names)))
    line_numbers = np.concatenate(numbers) if numbers else np.zeros(0, np.int64)
    return _TracksTable(f.path, {n: table[:, k] for k, n in enumerate(names)}, line_numbers)


def _chunk_by_line(path: Path, chunk: list[str], first_number: int, header: _Header, names: list[str]) -> np.ndarray:
    """The chunk's rows (R, len(names)) line by line; raises HighdFormatError at the first bad one."""
    rows = []
    for number, line in enumerate(chunk, start=first_number):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) != header.n_columns:
            problem = f"expected {header.n_columns} columns (as in the header), got {len(fields)}"
            raise HighdFormatError(path, number, problem)
        row = []
        for name in names:
            token = fields[header.columns[name]].strip()
            try:
                row.append(float(token))
            except ValueError:
                raise HighdFormatError(path, number, not_a_number(name, token), name) from None
        rows.append(row)
    return np.asarray(rows, np.float64).reshape(len(rows), len(names))


def _check_tracks(table: _TracksTable, meta: _TracksMeta) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Checks that each track is one block of consecutive frames with a tracksMeta row.

    Returns per track, in file order: its first row, its row count and its index in meta.
    """
    vid = table.values["id"].astype(np.int64)
    frame = table.values["frame"].astype(np.int64)
    same = vid[1:] == vid[:-1]
    skipped = np.flatnonzero(same & (frame[1:] != frame[:-1] + 1))
    if skipped.size:
        row = int(skipped[0]) + 1
        problem = f"frame must be {frame[row - 1] + 1} (frames of track {vid[row]} are consecutive), got {frame[row]}"
        raise HighdFormatError(table.path, table.line_of(row), problem, "frame")
    starts = np.flatnonzero(np.concatenate(([True], ~same)))
    counts = np.diff(np.append(starts, vid.size))
    track_ids = vid[starts]

    order = np.argsort(track_ids, kind="stable")
    repeated = np.flatnonzero(track_ids[order][1:] == track_ids[order][:-1])
    if repeated.size:
        row = int(starts[order[repeated + 1]].min())
        problem = f"id {vid[row]} resumes after other tracks (the rows of each track id must be contiguous)"
        raise HighdFormatError(table.path, table.line_of(row), problem, "id")

    meta_order = np.argsort(meta.ids)
    where = np.searchsorted(meta.ids[meta_order], track_ids)
    where = np.minimum(where, meta.ids.size - 1)
    meta_index = meta_order[where]
    unknown = np.flatnonzero(meta.ids[meta_index] != track_ids)
    if unknown.size:
        row = int(starts[unknown[0]])
        problem = f"track id {vid[row]} has no row in {_sibling_name(table.path, 'tracksMeta')}"
        raise HighdFormatError(table.path, table.line_of(row), problem, "id")

    if meta.num_frames is not None:
        differ = np.flatnonzero(meta.num_frames[meta_index] != counts)
        if differ.size:
            logger.warning(
                "%s: %d tracks have another number of rows than tracksMeta's numFrames (first: track %d)",
                table.path,
                differ.size,
                int(track_ids[differ[0]]),
            )
    absent = meta.ids.size - track_ids.size
    if absent:
        logger.info("%s: %d tracksMeta ids have no rows", table.path, absent)
    return starts, counts, meta_index


def _sibling_name(path: Path, kind: str) -> str:
    """'NN_tracksMeta.csv' beside NN_tracks.csv.gz, for messages."""
    return re.sub(r"_tracks\.csv", f"_{kind}.csv", path.name, count=1)


# ----------------------------------------------------------------------------------------------
# Resampling and the road frame


def _build(
    prefix: str,
    nn: str,
    meta: _RecordingMeta,
    tracks_meta: _TracksMeta,
    table: _TracksTable,
    starts: np.ndarray,
    counts: np.ndarray,
    meta_index: np.ndarray,
) -> list[Recording]:
    """The Recordings (upper, then lower) of a checked recording."""
    v = table.values
    rate = meta.frame_rate
    frame = v["frame"]
    first_k, n_out = grid(frame[starts], frame[starts + counts - 1], rate)
    keep = n_out >= MIN_TRACK_STEPS
    dropped = int((~keep).sum())
    if dropped:
        logger.info("%s: dropped %d tracks shorter than %d samples at 10 Hz", prefix, dropped, MIN_TRACK_STEPS)

    if not keep.any():
        logger.warning("%s: no track lasts %d samples at 10 Hz; nothing read", prefix, MIN_TRACK_STEPS)
        return []
    rows = np.repeat(keep, counts)  # (N,) the rows of kept tracks
    counts_kept = counts[keep]
    starts_kept = np.cumsum(counts_kept) - counts_kept  # first row of each kept track among rows
    centre_x = (v["x"] + 0.5 * v["width"])[rows]  # (N',) m, image x of the box centre
    centre_y = (v["y"] + 0.5 * v["height"])[rows]  # (N',) m, image y
    h = 1.0 / rate  # s between source samples
    if "xVelocity" in v and "yVelocity" in v:
        velocity_x, velocity_y = v["xVelocity"][rows], v["yVelocity"][rows]
    else:
        velocity_x = velocity_y = None
    if rate > 1.0 / DT_S:
        kernel = low_pass_kernel(rate)
        centre_x = low_pass(centre_x, starts_kept, counts_kept, kernel)
        centre_y = low_pass(centre_y, starts_kept, counts_kept, kernel)
        if velocity_x is not None:
            velocity_x = low_pass(velocity_x, starts_kept, counts_kept, kernel)
            velocity_y = low_pass(velocity_y, starts_kept, counts_kept, kernel)
    if velocity_x is None:
        velocity_x = slopes(centre_x, starts_kept, counts_kept, h)
        velocity_y = slopes(centre_y, starts_kept, counts_kept, h)

    # Where each output sample falls: u is its fractional source index within its track.
    first_k, n_out = first_k[keep], n_out[keep]
    track = np.repeat(np.arange(n_out.size), n_out)  # (Q,) index of each sample's track
    offsets = np.cumsum(n_out) - n_out  # (tracks,) first output sample of each track
    k = first_k[track] + (np.arange(track.size) - offsets[track])  # (Q,) 10 Hz frame
    first_frame = frame[starts[keep]]
    u = np.clip(k * (DT_S * rate) - first_frame[track], 0.0, counts_kept[track] - 1.0)
    i = np.minimum(np.floor(u).astype(np.int64), counts_kept[track] - 2)
    s = u - i
    base = starts_kept[track] + i
    image_x = hermite(centre_x, velocity_x, base, s, h)  # (Q,) m
    image_y = hermite(centre_y, velocity_y, base, s, h)  # (Q,) m
    nearest = starts_kept[track] + np.minimum(np.floor(u + 0.5).astype(np.int64), counts_kept[track] - 1)
    lane_src = v["laneId"][rows][nearest].astype(np.int64) if "laneId" in v else None

    direction = tracks_meta.direction[meta_index[keep]]  # per kept track
    sample_direction = direction[track]
    upper, lower = meta.upper, meta.lower
    x_ref = float(np.max(v["x"] + v["width"]))  # m, image x of the upper carriageway's y = 0
    lateral = np.where(sample_direction == 2, image_y - lower[0], upper[-1] - image_y)
    longitudinal = np.where(sample_direction == 2, image_x, x_ref - image_x)
    roads = {
        1: Road(f"highd{nn}_upper", _rounded(upper[-1] - upper[::-1])),
        2: Road(f"highd{nn}_lower", _rounded(lower - lower[0])),
    }
    lane = _lanes(lane_src, lateral, sample_direction, upper.size, lower.size, roads)

    v_class = tracks_meta.v_class[meta_index[keep]]
    if tracks_meta.width is not None:
        length = tracks_meta.width[meta_index[keep]]
    else:
        length = v["width"][starts[keep]]
    vehicle_ids = tracks_meta.ids[meta_index[keep]]
    by_direction: dict[int, list[Track]] = {1: [], 2: []}
    ends = offsets + n_out
    for j, (a, b) in enumerate(zip(offsets.tolist(), ends.tolist(), strict=True)):
        by_direction[int(direction[j])].append(
            Track(
                vehicle_id=int(vehicle_ids[j]),
                first_frame=int(first_k[j]),
                x=lateral[a:b],
                y=longitudinal[a:b],
                lane_id=lane[a:b],
                v_class=int(v_class[j]),
                length_m=float(length[j]),
            )
        )
    return [
        Recording(source=f"{prefix}#{DIRECTIONS[d]}", road=roads[d], tracks=tracks)
        for d, tracks in by_direction.items()
        if tracks
    ]


def _rounded(markings: np.ndarray) -> tuple[float, ...]:
    """Markings rounded to the micrometre, so that 24.96 - 21.0 reads 3.96, not 3.9600000000000009."""
    return tuple(round(float(m), 6) for m in markings)


def _lanes(
    lane_src: np.ndarray | None,
    lateral: np.ndarray,
    direction: np.ndarray,
    n_upper: int,
    n_lower: int,
    roads: dict[int, Road],
) -> np.ndarray:
    """lane_id (Q,) int64, 1 = leftmost lane in the direction of travel, 0 = none of its lanes.

    highD's laneId counts markings above the centre from the top of the image: upper lanes are
    2 .. U (2 on the right of that carriageway), the median U + 1, lower lanes U + 2 .. U + L
    (U + 2 on the left). Without a laneId column, the lane holding the lateral position.
    """
    if lane_src is not None:
        upper = n_upper + 1 - lane_src  # 1 .. U - 1 for the upper lanes
        lower = lane_src - (n_upper + 1)  # 1 .. L - 1 for the lower lanes
        lane = np.where(direction == 2, lower, upper)
        valid = np.where(direction == 2, (lower >= 1) & (lower <= n_lower - 1), (upper >= 1) & (upper <= n_upper - 1))
        return np.where(valid, lane, 0).astype(np.int64)
    lane = np.zeros(lateral.size, np.int64)
    for d, road in roads.items():
        m = road.markings_array()
        mine = direction == d
        x = lateral[mine]
        lane[mine] = np.where((x >= m[0]) & (x <= m[-1]), current_lane(x, m) + 1, 0)
    return lane
