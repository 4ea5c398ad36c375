"""NGSIM trajectory files: read one into a Recording, write a Recording as one.

Two layouts of the same 18 columns (COLUMNS below, as in the NGSIM data's documentation), told
apart by their content, not by the file name:

- native: the original release; whitespace-separated, no header, the columns in COLUMNS order;
- csv: a header row naming the columns, comma-separated, as data.transportation.gov exports them:
  names in any case and order (that export spells v_length), extra columns allowed (O_Zone, ...,
  Location), large numbers possibly quoted with thousands separators ("1,234.5").

In the file: feet, ft/s, ft/s^2, frames of 0.1 s, Global_Time in ms. In a Track: metres, with x
= Local_X (lateral from the left road edge) and y = Local_Y (longitudinal, direction of travel).
Both are NGSIM's front centre of the vehicle; they are kept as they are, since the features use
the lateral position and the derivatives of y, which a constant offset does not change.

Speed: an I-80 file has over a million rows, too many for Python to parse one by one, so the whole
table is parsed by numpy's C reader (np.loadtxt). Only when that fails does the scan run, to name
the offending line: it hands numpy _SCAN_CHUNK_LINES lines at a time and reads line by line only
the chunks numpy rejects, so a good file pays nothing for the error reporting. What a value must be
is training/data/checks.py's, shared with the highD reader. How long reading and writing take:
docs/PERFORMANCE.md, "Reading the data".
"""

from __future__ import annotations

import codecs
import logging
import os
import secrets
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.core.contract import DT_S
from training.data.checks import Rule, broken, first_broken, not_a_number
from training.data.roads import FT_TO_M, guess_road, road_named
from training.data.tracks import MIN_TRACK_STEPS, Recording, Road, Track

logger = logging.getLogger(__name__)

COLUMNS: tuple[str, ...] = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",  # ms since 1970-01-01 UTC
    "Local_X",  # ft, lateral from the left edge of the road
    "Local_Y",  # ft, longitudinal from the entry edge, in the direction of travel
    "Global_X",  # ft, state plane coordinates
    "Global_Y",
    "v_Length",  # ft
    "v_Width",  # ft
    "v_Class",  # 1 motorcycle, 2 car, 3 truck
    "v_Vel",  # ft/s
    "v_Acc",  # ft/s^2
    "Lane_ID",  # 1 = leftmost
    "Preceding",  # vehicle id, 0 = none
    "Following",  # vehicle id, 0 = none
    "Space_Headway",  # ft
    "Time_Headway",  # s
)
"""The 18 columns of an NGSIM file, in the order of the native format."""

FORMATS: tuple[str, ...] = ("native", "csv")

GLOBAL_TIME_EPOCH_MS = 1_113_433_200_000
"""Global_Time (ms) the writer gives frame 0: 2005-04-13 16:00 PDT, when I-80 recording began."""

DECIMALS = 3
"""Decimals of every length and speed written: 0.001 ft is 0.3 mm, far below NGSIM's noise."""

# The columns the reader uses and what each value must be. Ids and frames start at 1 in NGSIM
# (0 means "no vehicle" in Preceding / Following); Lane_ID 0 is "unknown" in a Track.
_RULES: dict[str, Rule] = {
    "Vehicle_ID": Rule.POSITIVE_INT,
    "Frame_ID": Rule.POSITIVE_INT,
    "Local_X": Rule.FINITE,
    "Local_Y": Rule.FINITE,
    "v_Length": Rule.FINITE,
    "v_Class": Rule.NON_NEGATIVE_INT,
    "Lane_ID": Rule.NON_NEGATIVE_INT,
}
# A CSV header must name these; without the others Tracks take their defaults (length 4.5 m,
# class 2, lane 0 = unknown), so that trimmed exports of positions only still load.
_REQUIRED: tuple[str, ...] = ("Vehicle_ID", "Frame_ID", "Local_X", "Local_Y")

# v_Width in feet per v_Class, for the writer: a Track carries no width.
_WIDTH_FT: dict[int, float] = {1: 3.0, 2: 6.0, 3: 8.5}


class NgsimFormatError(ValueError):
    """A file that is not a valid NGSIM file; the message is '<path>:<line>: <what is wrong>'."""

    def __init__(self, path: str | os.PathLike, line: int, problem: str):
        self.path = os.fspath(path)
        self.line = line
        self.problem = problem
        super().__init__(f"{self.path}:{line}: {problem}")


@dataclass(frozen=True)
class _Layout:
    """How a file's rows are laid out, found from its first non-blank line."""

    delimiter: str | None  # None: runs of spaces and tabs
    header_line: int  # physical line number (1-based) of the header row; 0 if there is none
    names: tuple[str, ...]  # every column of the file, spelled as there
    columns: dict[str, int]  # canonical name -> column index, for the _RULES columns present
    location: int | None  # index of the export's Location column, if any


@dataclass
class _Table:
    """The parsed values of the used columns, one entry per data row in file order."""

    values: dict[str, np.ndarray]  # canonical name -> (N,) float64, in file units
    location: np.ndarray | None  # (N,) str, the Location column if the file has one
    line_numbers: np.ndarray | None  # (N,) int, physical line of each row; None if not tracked

    @property
    def rows(self) -> int:
        return int(self.values["Vehicle_ID"].shape[0])


class _NotFast(Exception):
    """The fast path cannot vouch for its result; the scan decides."""


# ----------------------------------------------------------------------------------------------
# Reading


def read_ngsim(path: str | os.PathLike, road: Road | None = None) -> Recording:
    """Reads a native or CSV NGSIM file into one Track per continuous piece of each vehicle."""
    road = guess_road(path) if road is None else road
    layout = _sniff(path)
    table = _parse(path, layout)
    if table.rows == 0:
        raise NgsimFormatError(path, layout.header_line, "header row but no data rows")
    _check_values(path, layout, table)
    values = _select_location(path, layout, table, road)
    tracks = _split_tracks(values)
    logger.info("read %s: %d rows, %d tracks on road %s", os.fspath(path), table.rows, len(tracks), road.name)
    return Recording(source=os.fspath(path), road=road, tracks=tracks)


def _sniff(path: str | os.PathLike) -> _Layout:
    """Finds the delimiter and the header (if any) from the first non-blank line."""
    with open(path, "rb") as f:
        for number, raw in enumerate(f, start=1):
            if number == 1 and raw.startswith(codecs.BOM_UTF8):
                raw = raw[len(codecs.BOM_UTF8) :]  # spreadsheet exports start with one
            if raw.strip():
                break
        else:
            raise NgsimFormatError(path, 1, "file is empty (no rows)")
    try:
        line = raw.decode("utf-8").strip()
    except UnicodeDecodeError:
        raise NgsimFormatError(path, number, "not UTF-8 text") from None
    delimiter = "," if "," in line else None
    fields = [f.strip().strip('"').strip() for f in (line.split(",") if delimiter else line.split())]
    canonical = {name.lower(): name for name in COLUMNS}
    if not any(f.lower() in canonical for f in fields):
        # No column name: a headerless file, whose columns are the native 18 in order.
        return _Layout(delimiter, 0, COLUMNS, {n: COLUMNS.index(n) for n in _RULES}, None)

    index: dict[str, int] = {}
    for i, field in enumerate(fields):
        key = canonical.get(field.lower(), field.lower())
        if key in index and (key in COLUMNS or key == "location"):
            where = f"columns {index[key] + 1} and {i + 1}"
            raise NgsimFormatError(path, number, f"column {field} appears twice in the header ({where})")
        index.setdefault(key, i)
    for name in _REQUIRED:
        if name not in index:
            raise NgsimFormatError(path, number, f"header has no {name} column")
    columns = {name: index[name] for name in _RULES if name in index}
    return _Layout(delimiter, number, tuple(fields), columns, index.get("location"))


def _parse(path: str | os.PathLike, layout: _Layout) -> _Table:
    """Parses the used columns: numpy's C reader first, the scan if that fails."""
    with warnings.catch_warnings():
        # A header with no rows below it is reported by read_ngsim; the other warning is numpy's
        # note on blank lines and max_rows, which this reader does not use.
        warnings.filterwarnings("ignore", message="loadtxt: input contained no data")
        warnings.filterwarnings("ignore", message="Input line [0-9]+ contained no data")
        try:
            return _parse_fast(path, layout)
        except (ValueError, _NotFast):
            # Wrong column count, a non-number, bad UTF-8: the scan finds the line and names it.
            # It also returns the table if it finds nothing wrong, so a file the C reader merely
            # dislikes (e.g. whitespace-only lines in a CSV) still loads.
            return _scan(path, layout)


def _parse_fast(path: str | os.PathLike, layout: _Layout) -> _Table:
    """The whole file through np.loadtxt; raises ValueError or _NotFast when it cannot."""
    options = dict(delimiter=layout.delimiter, skiprows=layout.header_line, comments=None, encoding="utf-8-sig")
    if layout.header_line == 0 or layout.delimiter is None:
        # Every column parsed: np.loadtxt then also checks that every row has as many as the first.
        table = np.loadtxt(path, ndmin=2, **options)
        if table.shape[1] != len(layout.names):
            raise _NotFast
        values = {name: table[:, i] for name, i in layout.columns.items()}
        location = None
        if layout.location is not None:
            location = np.loadtxt(path, dtype=str, usecols=(layout.location,), ndmin=1, **options)
        return _Table(values, location, None)

    # A CSV with a header: extra columns may hold text, so only the used ones are parsed, and the
    # column count, which np.loadtxt does not check with usecols, is checked by counting commas.
    data = Path(path).read_bytes()
    if b'"' in data:
        text = _unquote(data.decode("utf-8-sig").replace("\r", ""))
        source: object = text.split("\n")
        commas = text.count(",")
    else:
        source = path
        commas = data.count(b",")
    usecols = sorted(layout.columns.values())
    table = np.loadtxt(source, usecols=usecols, ndmin=2, **options)
    if table.shape[0] == 0:
        raise _NotFast  # no data rows; the scan returns the empty table
    if commas != (len(layout.names) - 1) * (table.shape[0] + 1):  # + 1: the header's own commas
        raise _NotFast
    values = {name: table[:, usecols.index(i)] for name, i in layout.columns.items()}
    location = None
    if layout.location is not None:
        location = np.loadtxt(source, dtype=str, usecols=(layout.location,), ndmin=1, **options)
    return _Table(values, location, None)


def _unquote(text: str) -> str:
    """Drops double quotes and the thousands separators inside them: '"1,234.5"' -> '1234.5'."""
    parts = text.split('"')
    if len(parts) % 2 == 0:
        raise _NotFast  # an odd number of quotes: the scan names the line
    parts[1::2] = [p.replace(",", "") for p in parts[1::2]]
    return "".join(parts)


_SCAN_CHUNK_LINES = 20_000
"""The scan gives np.loadtxt this many lines at a time, and reads line by line only a chunk it
rejects: a bad line near the end of a large file costs the Python parse of one chunk, not of every
line before it."""


def _scan(path: str | os.PathLike, layout: _Layout) -> _Table:
    """Parses chunk by chunk; raises NgsimFormatError at the first line that is wrong."""
    data = Path(path).read_bytes()
    if data.startswith(codecs.BOM_UTF8):
        data = data[len(codecs.BOM_UTF8) :]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise NgsimFormatError(path, data.count(b"\n", 0, e.start) + 1, "not UTF-8 text") from None
    del data
    lines = text.replace("\r", "").split("\n")  # lines[i] is physical line i + 1

    # A native file must be numbers throughout (the fast path demands it too); a CSV only in the
    # columns used, since its extra columns may be text.
    parsed = list(range(len(layout.names))) if layout.header_line == 0 else sorted(layout.columns.values())
    pieces = []
    for start in range(layout.header_line, len(lines), _SCAN_CHUNK_LINES):
        chunk = lines[start : start + _SCAN_CHUNK_LINES]
        try:
            pieces.append(_chunk_fast(chunk, start + 1, layout, parsed))
        except (ValueError, _NotFast):
            pieces.append(_chunk_by_line(path, chunk, start + 1, layout, parsed))

    table = np.concatenate([p[0] for p in pieces]) if pieces else np.zeros((0, len(parsed)))
    where = {i: k for k, i in enumerate(parsed)}
    values = {name: table[:, where[i]] for name, i in layout.columns.items()}
    location = np.concatenate([p[2] for p in pieces]) if layout.location is not None and pieces else None
    numbers = np.concatenate([p[1] for p in pieces]) if pieces else np.zeros(0, np.int64)
    return _Table(values, location, numbers)


_Chunk = tuple[np.ndarray, np.ndarray, np.ndarray | None]  # rows (R, P), line numbers (R,), locations (R,)


def _chunk_fast(chunk: list[str], first_number: int, layout: _Layout, parsed: list[int]) -> _Chunk:
    """Lines through np.loadtxt, checked as _parse_fast checks a file; raises when it cannot."""
    if layout.delimiter == ",":
        text = "\n".join(chunk)
        if '"' in text:
            chunk = _unquote(text).split("\n")
    numbers = np.asarray([first_number + i for i, line in enumerate(chunk) if line.strip()], dtype=np.int64)
    if numbers.size == 0:
        return np.zeros((0, len(parsed))), numbers, (np.zeros(0, str) if layout.location is not None else None)
    options = dict(delimiter=layout.delimiter, comments=None)
    if layout.header_line == 0 or layout.delimiter is None:
        table = np.loadtxt(chunk, ndmin=2, **options)  # every column: the column count is checked
        if table.shape[1] != len(layout.names):
            raise _NotFast
        table = table[:, parsed]
    else:
        table = np.loadtxt(chunk, usecols=parsed, ndmin=2, **options)
        if sum(line.count(",") for line in chunk) != (len(layout.names) - 1) * numbers.size:
            raise _NotFast
    if table.shape[0] != numbers.size:
        raise _NotFast  # loadtxt skipped or kept a line the scan would not
    location = None
    if layout.location is not None:
        location = np.loadtxt(chunk, dtype=str, usecols=(layout.location,), ndmin=1, **options)
    return table, numbers, location


def _chunk_by_line(
    path: str | os.PathLike, chunk: list[str], first_number: int, layout: _Layout, parsed: list[int]
) -> _Chunk:
    """Lines one by one; raises NgsimFormatError at the first that is wrong."""
    n_columns = len(layout.names)
    expected = f"expected {n_columns} columns" + (" (as in the header)" if layout.header_line else "")
    rows: list[list[float]] = []
    numbers: list[int] = []
    locations: list[str] = []
    for number, raw in enumerate(chunk, start=first_number):
        line = raw.strip()
        if not line:
            continue
        if layout.delimiter == ",":
            if line.count('"') % 2:
                raise NgsimFormatError(path, number, "unbalanced double quote")
            fields = (_unquote(line) if '"' in line else line).split(",")
        else:
            fields = line.split()
        if len(fields) != n_columns:
            raise NgsimFormatError(path, number, f"{expected}, got {len(fields)}")
        row = []
        for i in parsed:
            token = fields[i].strip()
            try:
                row.append(float(token))
            except ValueError:
                raise NgsimFormatError(path, number, not_a_number(layout.names[i], token)) from None
        rows.append(row)
        numbers.append(number)
        if layout.location is not None:
            locations.append(fields[layout.location].strip())
    location = np.asarray(locations, dtype=str) if layout.location is not None else None
    table = np.asarray(rows, dtype=np.float64).reshape(len(rows), len(parsed))
    return table, np.asarray(numbers, dtype=np.int64), location


def _check_values(path: str | os.PathLike, layout: _Layout, table: _Table) -> None:
    """Raises NgsimFormatError at the first row whose used values break _RULES."""
    first = first_broken(table.values, _RULES)
    if first is None:
        return
    row, name = first
    line = int(table.line_numbers[row]) if table.line_numbers is not None else _line_of_row(path, layout, row)
    raise NgsimFormatError(path, line, broken(name, _RULES[name], float(table.values[name][row])))


def _line_of_row(path: str | os.PathLike, layout: _Layout, row: int) -> int:
    """Physical line number of data row `row` (0-based): the row-th non-blank line after the header."""
    seen = -1
    with open(path, encoding="utf-8-sig", errors="replace") as f:
        for number, line in enumerate(f, start=1):
            if number > layout.header_line and line.strip():
                seen += 1
                if seen == row:
                    return number
    raise AssertionError(f"row {row} not found in {os.fspath(path)}")  # the parser saw it


def _select_location(path: str | os.PathLike, layout: _Layout, table: _Table, road: Road) -> dict[str, np.ndarray]:
    """The rows of `road` when the export's Location column mixes several sites, else all rows."""
    if table.location is None:
        return table.values
    sites = [str(s) for s in np.unique(table.location)]
    if len(sites) <= 1:
        if sites and _site_road(sites[0]) not in (None, road.name):
            logger.warning("%s: Location is %r, but read as road %s", os.fspath(path), sites[0], road.name)
        return table.values
    # The full export holds every site in one file, with vehicle ids repeated across them: mixing
    # them would splice unrelated vehicles into one track.
    mine = [s for s in sites if _site_road(s) == road.name]
    if not mine:
        raise NgsimFormatError(
            path,
            layout.header_line,
            f"Location holds {', '.join(sites)}, none of them road {road.name}; pass the road to read",
        )
    keep = np.isin(table.location, mine)
    logger.info("%s: kept the %d rows of Location %s", os.fspath(path), int(keep.sum()), ", ".join(mine))
    return {name: v[keep] for name, v in table.values.items()}


def _site_road(site: str) -> str | None:
    """Name of the known road a Location value ('i-80', 'us-101') stands for, or None."""
    try:
        return road_named(site).name
    except ValueError:
        return None


def _split_tracks(values: dict[str, np.ndarray]) -> list[Track]:
    """Sorts rows by (vehicle, frame), drops duplicates, and cuts each vehicle at frame gaps."""
    vehicle = values["Vehicle_ID"].astype(np.int64)
    frame = values["Frame_ID"].astype(np.int64)
    # Two stable sorts, so that among rows of one (vehicle, frame) the first in the file wins.
    order = np.argsort(frame, kind="stable")
    order = order[np.argsort(vehicle[order], kind="stable")]
    vehicle, frame = vehicle[order], frame[order]

    duplicate = (vehicle[1:] == vehicle[:-1]) & (frame[1:] == frame[:-1])
    if duplicate.any():
        x_ft, y_ft = values["Local_X"][order], values["Local_Y"][order]
        differs = duplicate & ((x_ft[1:] != x_ft[:-1]) | (y_ft[1:] != y_ft[:-1]))
        logger.info("dropped %d duplicate (vehicle, frame) rows", int(duplicate.sum()))
        if differs.any():
            # Real I-80 files repeat rows identically; rows that disagree suggest a file that
            # concatenates several recordings (vehicle ids restart in each 15-minute period).
            logger.warning(
                "%d duplicate (vehicle, frame) rows disagree on the position; the first was kept "
                "(does the file mix recordings?)",
                int(differs.sum()),
            )
        keep = np.concatenate(([True], ~duplicate))
        order, vehicle, frame = order[keep], vehicle[keep], frame[keep]

    x = values["Local_X"][order] * FT_TO_M  # (N,) m, lateral from the left road edge
    y = values["Local_Y"][order] * FT_TO_M  # (N,) m, longitudinal
    lane = values["Lane_ID"][order].astype(np.int64) if "Lane_ID" in values else np.zeros(x.size, np.int64)
    v_class = values["v_Class"][order].astype(np.int64) if "v_Class" in values else None
    length_m = values["v_Length"][order] * FT_TO_M if "v_Length" in values else None

    breaks = (vehicle[1:] != vehicle[:-1]) | (frame[1:] != frame[:-1] + 1)
    starts = np.flatnonzero(np.concatenate(([True], breaks)))
    ends = np.append(starts[1:], vehicle.size)
    tracks: list[Track] = []
    segments: dict[int, int] = {}  # vehicle -> pieces kept so far
    short = 0
    for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
        if e - s < MIN_TRACK_STEPS:
            short += 1
            continue
        vid = int(vehicle[s])
        # Segments count the kept pieces, so a vehicle's first track is always '<id>' (segment 0).
        segment = segments.get(vid, 0)
        segments[vid] = segment + 1
        attributes: dict = {}
        if v_class is not None:
            attributes["v_class"] = int(v_class[s])
        if length_m is not None:
            attributes["length_m"] = float(length_m[s])
        tracks.append(
            Track(
                vehicle_id=vid,
                first_frame=int(frame[s]),
                x=x[s:e],
                y=y[s:e],
                lane_id=lane[s:e],
                segment=segment,
                **attributes,
            )
        )
    if short:
        logger.info("dropped %d pieces shorter than %d rows", short, MIN_TRACK_STEPS)
    return tracks


# ----------------------------------------------------------------------------------------------
# Writing


def write_ngsim(recording: Recording, path: str | os.PathLike, fmt: str = "native") -> None:
    """Writes every track as NGSIM rows in feet, "native" or "csv", atomically (temp + rename)."""
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {', '.join(FORMATS)}, got {fmt!r}")
    path = Path(path)
    separator = " " if fmt == "native" else ","
    by_vehicle: dict[int, list[Track]] = {}
    for track in recording.tracks:
        by_vehicle.setdefault(int(track.vehicle_id), []).append(track)

    # Same directory, so os.replace is a rename on one file system; a hidden, random name, so a
    # crash leaves nothing a glob for the data would pick up and two writers cannot collide.
    temporary = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
    with open(temporary, "x", encoding="utf-8", newline="\n") as f:
        try:
            if fmt == "csv":
                f.write(separator.join(COLUMNS) + "\n")
            for vid in sorted(by_vehicle):  # NGSIM's order: by vehicle, then by frame
                f.write(_vehicle_rows(vid, by_vehicle[vid], separator))
            f.flush()
            os.fsync(f.fileno())
        except BaseException:
            f.close()
            temporary.unlink(missing_ok=True)
            raise
    try:
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def _vehicle_rows(vid: int, tracks: list[Track], separator: str) -> str:
    """The rows of one vehicle (all its tracks, by frame) as text, each ending in a newline."""
    if vid < 1:
        raise ValueError(f"vehicle {vid}: NGSIM vehicle ids are positive (0 means 'none'), got {vid}")
    tracks = sorted(tracks, key=lambda t: int(t.first_frame))
    pieces = [(t, *_checked_arrays(t)) for t in tracks]
    previous_end = 0
    for t, x, _, _ in pieces:
        first = int(t.first_frame)
        if first < 1:
            raise ValueError(f"track {t.key}: first_frame must be >= 1 (NGSIM counts from 1), got {first}")
        if first < previous_end:
            raise ValueError(f"track {t.key}: overlaps the frames of another track of vehicle {vid}")
        previous_end = first + x.size
    total_frames = sum(x.size for _, x, _, _ in pieces)

    number = f"%.{DECIMALS}f"
    text = []
    for t, x, y, lane in pieces:
        frames = int(t.first_frame) + np.arange(x.size)  # (T,)
        x_ft, y_ft = x / FT_TO_M, y / FT_TO_M  # (T,) ft
        if x.size >= 2:
            v_vel = np.gradient(y_ft, DT_S)  # (T,) ft/s, central differences inside, one-sided at the ends
            v_acc = np.gradient(v_vel, DT_S)  # (T,) ft/s^2
        else:
            v_vel = v_acc = np.zeros(1)
        v_class = int(t.v_class)
        constant = {
            "Vehicle_ID": str(vid),
            "Total_Frames": str(total_frames),
            "v_Length": number % (float(t.length_m) / FT_TO_M),
            "v_Width": number % _WIDTH_FT.get(v_class, 6.0),
            "v_Class": str(v_class),
            "Preceding": "0",
            "Following": "0",
            "Space_Headway": number % 0.0,
            "Time_Headway": number % 0.0,
        }
        varying = {
            "Frame_ID": ("%d", frames),
            "Global_Time": ("%d", GLOBAL_TIME_EPOCH_MS + 100 * frames),  # ms, 100 ms a frame
            "Local_X": (number, x_ft),
            "Local_Y": (number, y_ft),
            "Global_X": (number, x_ft),  # no geo-reference: global equals local
            "Global_Y": (number, y_ft),
            "v_Vel": (number, v_vel),
            "v_Acc": (number, v_acc),
            "Lane_ID": ("%d", lane),
        }
        row = separator.join(constant[c] if c in constant else varying[c][0] for c in COLUMNS) + "\n"
        block = np.column_stack([varying[c][1] for c in COLUMNS if c in varying])  # (T, 9)
        # One % over the whole block: about twice as fast as formatting row by row.
        text.append((row * x.size) % tuple(block.ravel().tolist()))
    return "".join(text)


def _checked_arrays(track: Track) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y (T,) m and lane_id (T,) int of a track, or ValueError naming what is wrong."""
    x = np.asarray(track.x, dtype=np.float64)
    y = np.asarray(track.y, dtype=np.float64)
    lane = np.asarray(track.lane_id)
    if x.ndim != 1 or y.shape != x.shape or lane.shape != x.shape:
        raise ValueError(
            f"track {track.key}: x, y and lane_id must be (T,) arrays of one length, "
            f"got shapes {x.shape}, {y.shape}, {lane.shape}"
        )
    if x.size == 0:
        raise ValueError(f"track {track.key}: has no rows")
    for name, v in (("x", x), ("y", y)):
        bad = np.flatnonzero(~Rule.FINITE.holds(v))
        if bad.size:
            raise ValueError(f"track {track.key}: {name} is not finite at step {bad[0]}")
    if not np.issubdtype(lane.dtype, np.integer) or np.any(lane < 0):
        raise ValueError(f"track {track.key}: lane_id must be non-negative integers")
    if not Rule.POSITIVE.holds_for(float(track.length_m)):
        raise ValueError(f"track {track.key}: length_m must be {Rule.POSITIVE}, got {track.length_m}")
    return x, y, lane
