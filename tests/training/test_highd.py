"""The highD reader, on small recordings each test writes from analytic motion, and on the shared copy."""

from __future__ import annotations

import gzip
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from app.core.road import current_lane, off_road
from training.data.checks import Rule
from training.data.highd import HighdFormatError, is_highd, read_highd, recording_prefixes

# Image y of the lane markings, m: 3 + 3 lanes of 3.75 m. Upper lanes 2, 3, 4 (2 on the right of
# that carriageway, which drives towards -x), median 5, lower lanes 6, 7, 8 (8 on its right).
UPPER = (3.5, 7.25, 11.0, 14.75)
LOWER = (20.5, 24.25, 28.0, 31.75)
MARKINGS = (0.0, 3.75, 7.5, 11.25)  # both carriageways in the road frame


def lane_centre(lane_id: int) -> float:
    """Image y of the centre of highD lane lane_id."""
    markings = UPPER + LOWER
    return 0.5 * (markings[lane_id - 2] + markings[lane_id - 1])


@dataclass(frozen=True)
class Vehicle:
    """Analytic motion in the image frame: constant speed with a sinusoidal surge along x, and a
    smooth (tanh) move from one lane's centre to another's along y; an optional lateral wobble."""

    vid: int
    cls: str
    direction: int  # 1: upper, towards -x; 2: lower, towards +x
    x0: float  # image x of the centre at t = 0, m
    speed: float  # m/s
    from_lane: int  # highD lane ids
    to_lane: int
    t_span: tuple[float, float]  # s, the vehicle is recorded at the source frames inside it
    length: float = 4.5
    width: float = 1.9
    t_change: float = 4.0  # s, middle of the lane change
    tau: float = 1.0  # s, its time scale
    surge: float = 0.5  # m, amplitude of the sinusoid along x
    omega: float = 2 * math.pi * 0.2  # rad/s
    wobble: float = 0.0  # m, amplitude of a 10 Hz lateral wobble (a cosine)

    def centre(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sign = 1.0 if self.direction == 2 else -1.0
        cx = self.x0 + sign * (self.speed * t + self.surge * np.sin(self.omega * t))
        y_from, y_to = lane_centre(self.from_lane), lane_centre(self.to_lane)
        cy = y_from + (y_to - y_from) * 0.5 * (1 + np.tanh((t - self.t_change) / self.tau))
        cy = cy + self.wobble * np.cos(2 * math.pi * 10.0 * t)
        return cx, cy

    def velocity(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sign = 1.0 if self.direction == 2 else -1.0
        vx = sign * (self.speed + self.surge * self.omega * np.cos(self.omega * t))
        y_from, y_to = lane_centre(self.from_lane), lane_centre(self.to_lane)
        vy = (y_to - y_from) * 0.5 / self.tau / np.cosh((t - self.t_change) / self.tau) ** 2
        vy = vy - self.wobble * 2 * math.pi * 10.0 * np.sin(2 * math.pi * 10.0 * t)
        return vx, vy

    def frames(self, rate: float) -> np.ndarray:
        return np.arange(math.ceil(self.t_span[0] * rate - 1e-9), math.floor(self.t_span[1] * rate + 1e-9) + 1)


# One car changing lanes and one truck on the right, per direction. The car of the lower
# carriageway moves right (6 -> 7), the upper one left (3 -> 4, towards the median). Spans start
# off the 10 Hz grid at 25 Hz (0.12 s is 25 Hz frame 3; its first grid point is 0.2 s).
VEHICLES = (
    Vehicle(1, "Car", 2, x0=10.0, speed=30.0, from_lane=6, to_lane=7, t_span=(0.12, 8.0)),
    Vehicle(2, "Truck", 2, x0=40.0, speed=22.0, from_lane=8, to_lane=8, t_span=(0.6, 7.0), length=16.5, width=2.5),
    Vehicle(3, "Car", 1, x0=410.0, speed=35.0, from_lane=3, to_lane=4, t_span=(0.2, 8.0), length=4.2, width=1.8),
    Vehicle(4, "Truck", 1, x0=380.0, speed=24.0, from_lane=2, to_lane=2, t_span=(1.0, 6.52), length=12.0, width=2.4),
)
FIRST_FRAME = {  # 10 Hz frame of each vehicle's first sample, by hand from t_span
    5: {1: 2, 2: 6, 3: 2, 4: 10},  # 5 Hz frames 1, 3, 1, 5
    25: {1: 2, 2: 6, 3: 2, 4: 10},  # 25 Hz frames 3, 15, 5, 25
}
LAST_FRAME = {5: {1: 80, 2: 70, 3: 80, 4: 64}, 25: {1: 80, 2: 70, 3: 80, 4: 65}}  # 6.52 s: 25 Hz frame 163


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]] = field(default_factory=list)

    def column(self, name: str) -> list[str]:
        i = self.header.index(name)
        return [row[i] for row in self.rows]


def highd_lane(cy: float) -> int:
    """highD's laneId: 1 + the number of markings above the centre."""
    return 1 + sum(m < cy for m in UPPER + LOWER)


def highd_tables(vehicles=VEHICLES, rate: float = 5, nn: int = 7) -> dict[str, Table]:
    """The three tables of a recording of vehicles, sampled at rate Hz, in the shared copy's columns."""
    tracks = Table(["frame", "id", "x", "y", "width", "height", "xVelocity", "yVelocity", "xAcceleration", "laneId"])
    meta = Table(["id", "width", "height", "initialFrame", "finalFrame", "numFrames", "class", "drivingDirection"])
    for v in vehicles:
        frames = v.frames(rate)
        cx, cy = v.centre(frames / rate)
        vx, vy = v.velocity(frames / rate)
        for f, x, y, u, w in zip(frames, cx, cy, vx, vy, strict=True):
            row = [f, v.vid, x - v.length / 2, y - v.width / 2, v.length, v.width, u, w, 0.0, highd_lane(y)]
            tracks.rows.append([f"{value:.6f}" if isinstance(value, float) else str(value) for value in row])
        span = [str(frames[0]), str(frames[-1]), str(len(frames))]
        meta.rows.append([str(v.vid), f"{v.length}", f"{v.width}", *span, v.cls, str(v.direction)])
    recording = Table(["id", "frameRate", "upperLaneMarkings", "lowerLaneMarkings"])
    recording.rows.append([str(nn), str(rate), ";".join(map(str, UPPER)), ";".join(map(str, LOWER))])
    return {"recordingMeta": recording, "tracksMeta": meta, "tracks": tracks}


def write_highd(directory: Path, tables: dict[str, Table], nn: str = "07", gz: bool = False) -> str:
    """Writes the tables as NN_<kind>.csv (or .csv.gz) in directory; returns the prefix DIR/NN."""
    for kind, table in tables.items():
        text = "\n".join(",".join(row) for row in [table.header, *table.rows]) + "\n"
        path = directory / f"{nn}_{kind}.csv{'.gz' if gz else ''}"
        path.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    return str(directory / nn)


def x_ref(tables: dict[str, Table]) -> float:
    """The reader's reference for the upper carriageway: the largest x + width in the tracks."""
    t = tables["tracks"]
    return max(float(x) + float(w) for x, w in zip(t.column("x"), t.column("width"), strict=True))


def expected_road_frame(v: Vehicle, tables, first: int, last: int) -> tuple[np.ndarray, np.ndarray]:
    """The analytic centre at 10 Hz frames first..last, in the road frame of v's carriageway."""
    t = np.arange(first, last + 1) * 0.1
    cx, cy = v.centre(t)
    if v.direction == 2:
        return cy - LOWER[0], cx
    return UPPER[-1] - cy, x_ref(tables) - cx


def by_id(recording) -> dict:
    return {t.vehicle_id: t for t in recording.tracks}


# ---------------------------------------------------------------------------------------------
# Reading analytic recordings

# Largest distance (m) from the analytic centre, (inside, within 0.4 s of a track's ends). Measured:
# Hermite with the recorded velocities at 5 Hz is within 0.03 mm on this motion (the positions are
# written to 1e-6 m); at 25 Hz the anti-aliasing FIR is within 0.1 mm inside, and up to 6 mm off at
# the end samples, where it runs on a line extrapolated past the end that misses the surge's
# acceleration (0.8 m/s^2).
TOLERANCE_M = {5: (1e-4, 1e-4), 25: (3e-4, 1e-2)}


def assert_close(actual: np.ndarray, expected: np.ndarray, rate: int) -> None:
    inside, ends = TOLERANCE_M[rate]
    np.testing.assert_allclose(actual, expected, rtol=0, atol=ends)
    np.testing.assert_allclose(actual[4:-4], expected[4:-4], rtol=0, atol=inside)


@pytest.mark.parametrize("rate, gz", [(5, True), (5, False), (25, True), (25, False)])
def test_both_directions_are_read_into_the_road_frame(tmp_path, rate, gz):
    tables = highd_tables(rate=rate)
    prefix = write_highd(tmp_path, tables, gz=gz)
    upper, lower = read_highd(prefix)

    assert (upper.source, lower.source) == (f"{prefix}#upper", f"{prefix}#lower")
    assert (upper.road.name, lower.road.name) == ("highd07_upper", "highd07_lower")
    assert upper.road.markings == lower.road.markings == MARKINGS
    assert sorted(by_id(upper)) == [3, 4] and sorted(by_id(lower)) == [1, 2]
    for v in VEHICLES:
        track = by_id(upper if v.direction == 1 else lower)[v.vid]
        first, last = FIRST_FRAME[rate][v.vid], LAST_FRAME[rate][v.vid]
        assert (track.first_frame, len(track), track.segment) == (first, last - first + 1, 0)
        x, y = expected_road_frame(v, tables, first, last)
        assert_close(track.x, x, rate)
        assert_close(track.y, y, rate)
        assert np.all(np.diff(track.y) > 0)  # forwards, in both directions
        assert track.v_class == {"Car": 2, "Truck": 3}[v.cls]
        assert track.length_m == v.length
    for recording in (upper, lower):
        car, truck = sorted(recording.tracks, key=lambda t: t.v_class)
        assert truck.x.min() > car.x.max()  # the truck keeps to the right-hand lane
        assert set(truck.lane_id.tolist()) == {3}  # lanes 1 (left) .. 3 (right)
    # The lower car moves right (lane 1 -> 2), the upper car left (lane 2 -> 1, towards the median).
    assert by_id(lower)[1].lane_id[[0, -1]].tolist() == [1, 2]
    assert by_id(upper)[3].lane_id[[0, -1]].tolist() == [2, 1]
    assert by_id(lower)[1].x[-1] - by_id(lower)[1].x[0] == pytest.approx(3.75, abs=0.01)
    assert by_id(upper)[3].x[-1] - by_id(upper)[3].x[0] == pytest.approx(-3.75, abs=0.01)


def test_a_recording_is_named_by_any_of_its_files_or_its_prefix(tmp_path):
    prefix = write_highd(tmp_path, highd_tables(), gz=True)
    reference = read_highd(prefix)
    for name in ("07_tracks.csv.gz", "07_tracksMeta.csv.gz", "07_recordingMeta.csv.gz"):
        recordings = read_highd(tmp_path / name)
        assert [r.source for r in recordings] == [r.source for r in reference]
        assert [len(r.tracks) for r in recordings] == [len(r.tracks) for r in reference]


def test_a_mix_of_plain_and_gzipped_files_is_read(tmp_path):
    tables = highd_tables()
    write_highd(tmp_path, {"tracks": tables["tracks"]}, gz=True)
    prefix = write_highd(tmp_path, {k: tables[k] for k in ("recordingMeta", "tracksMeta")}, gz=False)
    assert [len(r.tracks) for r in read_highd(prefix)] == [2, 2]


def test_a_10_hz_wobble_is_filtered_out_when_decimating_25_hz(tmp_path):
    # Sampled at 0.1 s without a low-pass, a 10 Hz cosine of 0.1 m aliases to a constant 0.1 m.
    wobbly = Vehicle(1, "Car", 2, x0=10.0, speed=30.0, from_lane=6, to_lane=7, t_span=(0.0, 8.0), wobble=0.1)
    smooth = Vehicle(1, "Car", 2, x0=10.0, speed=30.0, from_lane=6, to_lane=7, t_span=(0.0, 8.0))
    tables = highd_tables([wobbly], rate=25)
    (recording,) = read_highd(write_highd(tmp_path, tables))
    (track,) = recording.tracks
    x, _ = expected_road_frame(smooth, tables, 0, 80)
    error = np.abs(track.x - x)
    assert error[4:-4].max() < 0.001  # inside, under 1 % of it is left;
    assert error.max() < 0.02  # at the ends, where the filter runs on extrapolated samples, 15 %


def test_without_velocity_columns_the_slopes_are_estimated(tmp_path):
    tables = highd_tables(rate=5)
    tracks = tables["tracks"]
    keep = [i for i, name in enumerate(tracks.header) if name not in ("xVelocity", "yVelocity")]
    tables["tracks"] = Table([tracks.header[i] for i in keep], [[row[i] for i in keep] for row in tracks.rows])
    upper, lower = read_highd(write_highd(tmp_path, tables))
    for v in VEHICLES:
        track = by_id(upper if v.direction == 1 else lower)[v.vid]
        x, y = expected_road_frame(v, tables, track.first_frame, track.first_frame + len(track) - 1)
        # Finite-difference slopes at 0.2 s: still within a centimetre on this smooth motion.
        np.testing.assert_allclose(track.x, x, rtol=0, atol=0.01)
        np.testing.assert_allclose(track.y, y, rtol=0, atol=0.01)


def test_extra_columns_are_ignored_and_column_order_is_free(tmp_path):
    tables = highd_tables()
    (tmp_path / "plain").mkdir()
    reference = read_highd(write_highd(tmp_path / "plain", tables))
    shuffled = {}
    rng = np.random.default_rng(1)
    for kind, table in tables.items():
        header = [*table.header, "note"]
        rows = [[*row, "free text"] for row in table.rows]
        order = rng.permutation(len(header))
        shuffled[kind] = Table([header[i] for i in order], [[row[i] for i in order] for row in rows])
    (tmp_path / "shuffled").mkdir()
    recordings = read_highd(write_highd(tmp_path / "shuffled", shuffled))
    for mine, theirs in zip(recordings, reference, strict=True):
        assert mine.road == theirs.road
        for a, b in zip(mine.tracks, theirs.tracks, strict=True):
            for name in ("vehicle_id", "first_frame", "v_class", "length_m"):
                assert getattr(a, name) == getattr(b, name)
            np.testing.assert_array_equal(a.x, b.x)
            np.testing.assert_array_equal(a.y, b.y)
            np.testing.assert_array_equal(a.lane_id, b.lane_id)


def test_without_a_lane_column_lanes_come_from_the_position(tmp_path):
    tables = highd_tables()
    tracks = tables["tracks"]
    keep = [i for i, name in enumerate(tracks.header) if name != "laneId"]
    tables["tracks"] = Table([tracks.header[i] for i in keep], [[row[i] for i in keep] for row in tracks.rows])
    for recording in read_highd(write_highd(tmp_path, tables)):
        for track in recording.tracks:
            assert track.lane_id.tolist() == (current_lane(track.x, np.asarray(MARKINGS)) + 1).tolist()


def test_tracks_too_short_for_two_samples_are_dropped_and_empty_directions_left_out(tmp_path):
    vehicles = [
        Vehicle(1, "Car", 2, x0=10.0, speed=30.0, from_lane=6, to_lane=6, t_span=(0.2, 0.2)),  # 1 sample
        Vehicle(2, "Car", 2, x0=50.0, speed=30.0, from_lane=7, to_lane=7, t_span=(0.2, 0.4)),  # 3 samples
        Vehicle(3, "Car", 1, x0=300.0, speed=30.0, from_lane=3, to_lane=3, t_span=(0.24, 0.28)),  # none at 10 Hz
    ]
    (recording,) = read_highd(write_highd(tmp_path, highd_tables(vehicles, rate=25)))
    assert recording.source.endswith("#lower")
    assert [(t.vehicle_id, t.first_frame, len(t)) for t in recording.tracks] == [(2, 2, 3)]


def test_a_recording_of_only_too_short_tracks_gives_no_recordings(tmp_path):
    vehicles = [Vehicle(1, "Car", 2, x0=10.0, speed=30.0, from_lane=6, to_lane=6, t_span=(0.2, 0.2))]
    assert read_highd(write_highd(tmp_path, highd_tables(vehicles))) == []


# ---------------------------------------------------------------------------------------------
# Bad input


def set_cell(kind: str, row: int, column: str, value: str):
    def mutate(tables):
        tables[kind].rows[row][tables[kind].header.index(column)] = value

    return mutate


def drop_column(kind: str, column: str):
    def mutate(tables):
        i = tables[kind].header.index(column)
        tables[kind].header.pop(i)
        for row in tables[kind].rows:
            row.pop(i)

    return mutate


def drop_meta_of(vid: int):
    def mutate(tables):
        tables["tracksMeta"].rows = [r for r in tables["tracksMeta"].rows if r[0] != str(vid)]

    return mutate


def move_last_row_of(vid: int):
    def mutate(tables):
        rows = tables["tracks"].rows
        last = max(i for i, r in enumerate(rows) if r[1] == str(vid))
        rows.append(rows.pop(last))

    return mutate


def first_line_of(vid: int):
    """Line (1-based, header on 1) of vehicle vid's first row in the tracks file of highd_tables()."""
    rows = highd_tables()["tracks"].rows
    return 2 + next(i for i, r in enumerate(rows) if r[1] == str(vid))


N_TRACK_ROWS = len(highd_tables()["tracks"].rows)

REC, META, TRACKS = "recordingMeta", "tracksMeta", "tracks"

# (case, file at fault, mutation, line, column named in the message; None: no one column at fault)
BAD_INPUT = [
    ("no frame column", TRACKS, drop_column(TRACKS, "frame"), 1, "frame"),
    ("no y column", TRACKS, drop_column(TRACKS, "y"), 1, "y"),
    ("no height column", TRACKS, drop_column(TRACKS, "height"), 1, "height"),
    ("no class column", META, drop_column(META, "class"), 1, "class"),
    ("no direction column", META, drop_column(META, "drivingDirection"), 1, "drivingDirection"),
    ("no frameRate column", REC, drop_column(REC, "frameRate"), 1, "frameRate"),
    ("no markings column", REC, drop_column(REC, "lowerLaneMarkings"), 1, "lowerLaneMarkings"),
    ("x not a number", TRACKS, set_cell(TRACKS, 7, "x", "abc"), 9, "x"),
    ("y is NaN", TRACKS, set_cell(TRACKS, 10, "y", "nan"), 12, "y"),
    ("xVelocity infinite", TRACKS, set_cell(TRACKS, -1, "xVelocity", "inf"), N_TRACK_ROWS + 1, "xVelocity"),
    ("width zero", TRACKS, set_cell(TRACKS, 3, "width", "0"), 5, "width"),
    ("frame not an integer", TRACKS, set_cell(TRACKS, 4, "frame", "5.5"), 6, "frame"),
    ("frames not consecutive", TRACKS, set_cell(TRACKS, 5, "frame", "7"), 7, "frame"),
    ("track resumes later", TRACKS, move_last_row_of(1), N_TRACK_ROWS + 1, "id"),
    ("track not in tracksMeta", TRACKS, drop_meta_of(2), first_line_of(2), "id"),
    ("row too short", TRACKS, lambda t: t[TRACKS].rows[3].pop(), 5, None),
    ("tracks without rows", TRACKS, lambda t: t[TRACKS].rows.clear(), 1, None),
    ("direction 3", META, set_cell(META, 1, "drivingDirection", "3"), 3, "drivingDirection"),
    ("direction missing", META, set_cell(META, 2, "drivingDirection", ""), 4, "drivingDirection"),
    ("unknown class", META, set_cell(META, 0, "class", "Spaceship"), 2, "class"),
    ("meta id twice", META, set_cell(META, 1, "id", "1"), 3, "id"),
    ("meta id not a number", META, set_cell(META, 3, "id", "four"), 5, "id"),
    ("markings not sorted", REC, set_cell(REC, 0, "upperLaneMarkings", "3.5;11;7.25;14.75"), 2, "upperLaneMarkings"),
    ("one marking", REC, set_cell(REC, 0, "lowerLaneMarkings", "20.5"), 2, "lowerLaneMarkings"),
    ("marking not a number", REC, set_cell(REC, 0, "lowerLaneMarkings", "20.5;x;28"), 2, "lowerLaneMarkings"),
    ("marking infinite", REC, set_cell(REC, 0, "upperLaneMarkings", "3.5;inf"), 2, "upperLaneMarkings"),
    ("carriageways overlap", REC, set_cell(REC, 0, "lowerLaneMarkings", "14;20"), 2, "lowerLaneMarkings"),
    ("frameRate zero", REC, set_cell(REC, 0, "frameRate", "0"), 2, "frameRate"),
    ("frameRate text", REC, set_cell(REC, 0, "frameRate", "fast"), 2, "frameRate"),
]


@pytest.mark.parametrize("gz", [False, True])
@pytest.mark.parametrize("case, kind, mutate, line, column", BAD_INPUT, ids=[c[0] for c in BAD_INPUT])
def test_bad_input_names_file_line_and_column(tmp_path, case, kind, mutate, line, column, gz):
    tables = highd_tables()
    mutate(tables)
    prefix = write_highd(tmp_path, tables, gz=gz)
    path = f"{prefix}_{kind}.csv" + (".gz" if gz else "")
    with pytest.raises(HighdFormatError) as info:
        read_highd(prefix)
    e = info.value
    assert str(e).startswith(f"{path}:{line}: "), str(e)
    assert (e.path, e.line, e.column) == (path, line, column), str(e)
    if column is not None:
        assert column in e.problem, str(e)


# The wording of a broken value rule is the NGSIM reader's too (training/data/checks.py): a bulk-checked
# value as a number, a value of a one-row-per-track file as its token.
WORDED = [
    ("width zero", set_cell(TRACKS, 3, "width", "0"), "width must be a positive number, got 0"),
    ("frame fraction", set_cell(TRACKS, 4, "frame", "5.5"), "frame must be a non-negative integer, got 5.5"),
    ("y NaN", set_cell(TRACKS, 10, "y", "nan"), "y must be a finite number, got nan"),
    ("x text", set_cell(TRACKS, 7, "x", "abc"), "x is not a number: 'abc'"),
    ("meta id negative", set_cell(META, 3, "id", "-4"), "id must be a non-negative integer, got '-4'"),
    ("frameRate zero", set_cell(REC, 0, "frameRate", "0"), "frameRate must be a positive number, got '0'"),
]


@pytest.mark.parametrize("mutate, problem", [c[1:] for c in WORDED], ids=[c[0] for c in WORDED])
def test_a_broken_value_rule_is_worded_as_in_every_reader(tmp_path, mutate, problem):
    tables = highd_tables()
    mutate(tables)
    with pytest.raises(HighdFormatError) as info:
        read_highd(write_highd(tmp_path, tables))
    assert info.value.problem == problem, str(info.value)


VALUES = [0.0, 1.0, 2.5, -1.0, -0.5, 1e300, 2.0**53, 2.0**53 + 2, math.inf, -math.inf, math.nan]


@pytest.mark.parametrize("rule", list(Rule))
def test_a_rule_holds_alike_for_one_value_and_for_a_column(rule):
    # The meta files are checked value by value, the tracks file by column: both must refuse the same.
    column = rule.holds(np.asarray(VALUES))
    assert [rule.holds_for(v) for v in VALUES] == column.tolist()


@pytest.mark.parametrize("kind", ["recordingMeta", "tracksMeta", "tracks"])
def test_a_missing_file_is_named(tmp_path, kind):
    prefix = write_highd(tmp_path, highd_tables(), gz=True)
    Path(f"{prefix}_{kind}.csv.gz").unlink()
    with pytest.raises(HighdFormatError, match=rf"^{prefix}_{kind}\.csv:0: missing file: .*07_{kind}\.csv\.gz"):
        read_highd(prefix)


def test_a_broken_gzip_file_and_a_doubled_file_are_errors(tmp_path):
    prefix = write_highd(tmp_path, highd_tables(), gz=True)
    Path(f"{prefix}_tracksMeta.csv.gz").write_bytes(b"not gzip at all")
    with pytest.raises(HighdFormatError, match=r"07_tracksMeta\.csv\.gz:0: not a readable gzip file"):
        read_highd(prefix)
    write_highd(tmp_path, highd_tables(), gz=False)  # now both NN_tracks.csv and NN_tracks.csv.gz
    with pytest.raises(HighdFormatError, match=r"07_recordingMeta\.csv:0: both .* exist"):
        read_highd(prefix)


def test_a_name_that_is_no_recording_is_an_error(tmp_path):
    with pytest.raises(HighdFormatError, match="not a highD recording"):
        read_highd(tmp_path / "i80.txt")


# ---------------------------------------------------------------------------------------------
# Finding recordings


def test_recording_prefixes_lists_recordings_by_number(tmp_path):
    for name in ("10_tracks.csv", "2_tracks.csv.gz", "02_tracksMeta.csv", "7_recordingMeta.csv", "01_tracks.csv.gz"):
        (tmp_path / name).write_text("")
    (tmp_path / "1_tracks.txt").write_text("")
    assert recording_prefixes(tmp_path) == [str(tmp_path / nn) for nn in ("01", "2", "10")]
    (tmp_path / "empty").mkdir()
    assert recording_prefixes(tmp_path / "empty") == []


@pytest.mark.parametrize(
    "name, expected",
    [
        ("07_tracks.csv", True),
        ("07_tracks.csv.gz", True),
        ("07_tracksMeta.csv", True),
        ("07_recordingMeta.csv.gz", True),
        ("99_tracks.csv", True),  # by name alone: read_highd then says what is missing
        ("07", True),  # a prefix whose files exist
        ("08", False),  # a prefix without files
        ("07_tracks.txt", False),
        ("07_lanes.csv", False),
        ("i80-0400.txt", False),
        ("tracks.csv", False),
    ],
)
def test_is_highd(tmp_path, name, expected):
    write_highd(tmp_path, highd_tables(), gz=True)
    assert is_highd(tmp_path / name) is expected
    assert is_highd(str(tmp_path / name)) is expected


# ---------------------------------------------------------------------------------------------
# The shared copy (../shared/data/highd, README there)

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "highd"
# numVehicles of its README's table: the tracksMeta rows (vehicles the converter lost are not in it).
VEHICLES_IN_README = {"01": 1033, "26": 2726, "30": 2123, "36": 2518, "43": 2253}
# Known artefacts of recording 26 (congested): 100496 drives into the median (its README); 496
# starts by rolling back about 2.5 m in its first second (xVelocity up to +1 m/s on a carriageway
# driving towards -x), and the truck 1407 stops at the image edge and backs off at up to 2.3 m/s.
LEAVES_ITS_ROAD = {("26", "100496")}
GOES_BACKWARDS = {("26", "496"), ("26", "1407")}


@pytest.mark.skipif(not SHARED.is_dir(), reason=f"the shared highD copy is not at {SHARED}")
def test_every_shared_recording_reads_sensibly():
    prefixes = recording_prefixes(SHARED)
    assert [Path(p).name for p in prefixes] == sorted(VEHICLES_IN_README)
    start = time.perf_counter()
    recordings = {Path(p).name: read_highd(p) for p in prefixes}
    elapsed = time.perf_counter() - start
    assert elapsed < 10, f"reading all five took {elapsed:.1f} s"

    leaves, backwards = set(), set()
    for nn, (upper, lower) in recordings.items():
        assert (upper.road.name, lower.road.name) == (f"highd{nn}_upper", f"highd{nn}_lower")
        n = len(upper.tracks) + len(lower.tracks)
        assert 0.995 * VEHICLES_IN_README[nn] <= n <= VEHICLES_IN_README[nn], (nn, n)
        for recording in (upper, lower):
            markings = recording.road.markings_array()
            assert markings[0] == 0.0 and len(markings) in (3, 4)  # 2 or 3 lanes
            samples = in_lane = 0
            for track in recording.tracks:
                if off_road(track.x, markings).any():
                    leaves.add((nn, track.key))
                if track.y[-1] <= track.y[0] or np.diff(track.y).min() < -0.1:
                    backwards.add((nn, track.key))
                known = track.lane_id > 0
                samples += int(known.sum())
                in_lane += int((current_lane(track.x[known], markings) + 1 == track.lane_id[known]).sum())
            assert in_lane >= 0.99 * samples  # highD's laneId agrees with the lateral position

            # Trucks keep right: on average over half a lane right of cars, mostly in the rightmost lane.
            cars = np.concatenate([t.x for t in recording.tracks if t.v_class == 2])
            trucks = [t for t in recording.tracks if t.v_class == 3]
            assert np.concatenate([t.x for t in trucks]).mean() > cars.mean() + 2.0, recording.source
            rightmost = np.concatenate([t.lane_id == len(markings) - 1 for t in trucks])
            assert rightmost.mean() > 0.7, recording.source
    assert leaves == LEAVES_ITS_ROAD
    assert backwards == GOES_BACKWARDS
