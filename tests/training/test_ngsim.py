"""The NGSIM reader and writer, on small files each test writes itself, and the known roads."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.road import validate_markings
from training.data import ngsim
from training.data.ngsim import (
    COLUMNS,
    GLOBAL_TIME_EPOCH_MS,
    NgsimFormatError,
    read_ngsim,
    write_ngsim,
)
from training.data.roads import I80, ROADS, US101, guess_road, road_named
from training.data.tracks import Recording, Track

FT = 0.3048  # m


def native_row(vid, frame, x_ft, y_ft, lane=2, v_class=2, length_ft=15.0, sep=" ") -> str:
    """One native row with the given values and plausible others (18 fields)."""
    values = {
        "Vehicle_ID": vid,
        "Frame_ID": frame,
        "Total_Frames": 100,
        "Global_Time": 1113433136100 + 100 * frame,
        "Local_X": x_ft,
        "Local_Y": y_ft,
        "Global_X": 6042000.5,
        "Global_Y": 2133000.25,
        "v_Length": length_ft,
        "v_Width": 6.0,
        "v_Class": v_class,
        "v_Vel": 40.0,
        "v_Acc": 0.0,
        "Lane_ID": lane,
        "Preceding": 0,
        "Following": 0,
        "Space_Headway": 0.0,
        "Time_Headway": 0.0,
    }
    return sep.join(str(values[c]) for c in COLUMNS)


def write_text(tmp_path, name: str, lines: list[str]) -> str:
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return str(path)


def by_key(recording: Recording) -> dict[str, Track]:
    return {t.key: t for t in recording.tracks}


# ---------------------------------------------------------------------------------------------
# Reading


def test_native_file_is_converted_from_feet_to_metres(tmp_path):
    path = write_text(
        tmp_path,
        "i80.txt",
        [native_row(7, 10, 18.0, 100.0, lane=2, v_class=3, length_ft=40.0), native_row(7, 11, 18.5, 104.0)],
    )
    recording = read_ngsim(path)
    assert recording.source == path
    assert recording.road == I80
    (track,) = recording.tracks
    assert (track.vehicle_id, track.first_frame, track.segment, len(track)) == (7, 10, 0, 2)
    np.testing.assert_allclose(track.x, [18.0 * FT, 18.5 * FT])  # 5.4864, 5.6388 m
    np.testing.assert_allclose(track.y, [30.48, 104.0 * FT])
    assert track.length_m == pytest.approx(12.192)  # 40 ft, taken from the first row
    assert track.v_class == 3
    assert track.lane_id.tolist() == [2, 2]
    assert track.lane_id.dtype.kind == "i"


def test_shuffled_rows_are_sorted_by_vehicle_and_frame(tmp_path):
    rows = [native_row(vid, f, 6.0, 10.0 * f) for vid in (3, 1) for f in range(1, 9)]
    rng = np.random.default_rng(0)
    shuffled = [rows[i] for i in rng.permutation(len(rows))]
    recording = read_ngsim(write_text(tmp_path, "i80.txt", shuffled))
    assert [t.vehicle_id for t in recording.tracks] == [1, 3]
    for track in recording.tracks:
        assert track.first_frame == 1
        np.testing.assert_allclose(track.y, 10.0 * np.arange(1, 9) * FT)


def test_duplicate_vehicle_frame_rows_are_dropped_keeping_the_first(tmp_path, caplog):
    lines = [
        native_row(4, 1, 6.0, 10.0),
        native_row(4, 2, 6.0, 20.0),
        native_row(4, 2, 6.0, 20.0),  # exact repeat, as in the real I-80 files
        native_row(4, 3, 6.0, 30.0),
        native_row(4, 3, 9.0, 99.0),  # same key, other values: the first one wins
    ]
    (track,) = read_ngsim(write_text(tmp_path, "i80.txt", lines)).tracks
    np.testing.assert_allclose(track.y, np.array([10.0, 20.0, 30.0]) * FT)
    np.testing.assert_allclose(track.x, np.full(3, 6.0 * FT))
    assert "1 duplicate (vehicle, frame) rows disagree" in caplog.text  # only the second pair differs


def test_a_gap_in_frames_splits_a_vehicle_into_tracks(tmp_path):
    frames = [1, 2, 3, 6, 7, 8, 9, 20]  # gaps after 3 and 9; frame 20 alone is too short to keep
    lines = [native_row(5, f, 6.0, 10.0 * f) for f in frames] + [native_row(6, f, 6.0, f) for f in (1, 2)]
    tracks = by_key(read_ngsim(write_text(tmp_path, "i80.txt", lines)))
    assert sorted(tracks) == ["5", "5.1", "6"]
    assert (tracks["5"].first_frame, len(tracks["5"]), tracks["5"].segment) == (1, 3, 0)
    assert (tracks["5.1"].first_frame, len(tracks["5.1"]), tracks["5.1"].segment) == (6, 4, 1)


def test_blank_lines_and_windows_line_ends_are_accepted(tmp_path):
    path = tmp_path / "i80.txt"
    body = "\r\n".join(["", native_row(1, 1, 6.0, 1.0), "   ", native_row(1, 2, 6.0, 2.0), ""])
    path.write_bytes(body.encode())
    (track,) = read_ngsim(path).tracks
    np.testing.assert_allclose(track.y, [FT, 2 * FT])


CSV_HEADER = (
    "Location,local_y,VEHICLE_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Global_X,Global_Y,"
    "v_length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,Preceding,Following,Space_Headway,Time_Headway"
)


def csv_row(vid, frame, x_ft, y_ft, location="i-80", lane=3) -> str:
    """A row under CSV_HEADER: other order, extra text columns, large numbers quoted with commas."""
    y = f'"{y_ft:,.3f}"'  # e.g. "1,234.500"
    global_time = f'"{1113433136100 + 100 * frame:,}"'
    return (
        f'{location},{y},{vid},{frame},100,{global_time},{x_ft},"6,042,000.5","2,133,000.2",'
        f"15.0,6.0,2,40.0,0.0,{lane},,0,0,0.0,0.0"
    )


def test_csv_export_with_other_order_case_extra_columns_and_quoted_numbers(tmp_path):
    lines = [CSV_HEADER] + [csv_row(9, f, 30.0, 1200.0 + 5 * f) for f in (3, 1, 2)]
    path = tmp_path / "export.csv"
    path.write_bytes(b"\xef\xbb\xbf" + ("\n".join(lines) + "\n").encode())  # with a spreadsheet's BOM
    (track,) = read_ngsim(path).tracks
    assert (track.vehicle_id, track.first_frame, len(track)) == (9, 1, 3)
    np.testing.assert_allclose(track.y, (1200.0 + 5 * np.arange(1, 4)) * FT)  # "1,205.000" ft
    np.testing.assert_allclose(track.x, np.full(3, 30.0 * FT))
    assert track.length_m == pytest.approx(15.0 * FT)
    assert track.lane_id.tolist() == [3, 3, 3]


def test_csv_and_native_of_the_same_rows_read_the_same(tmp_path):
    rows = [(2, f, 6.5 + 0.1 * f, 50.0 + 4 * f) for f in range(1, 6)]
    native = read_ngsim(write_text(tmp_path, "a.txt", [native_row(*r) for r in rows]))
    csv = read_ngsim(write_text(tmp_path, "a.csv", [",".join(COLUMNS)] + [native_row(*r, sep=",") for r in rows]))
    (a,), (b,) = native.tracks, csv.tracks
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.y, b.y)
    assert (a.key, a.first_frame, a.length_m) == (b.key, b.first_frame, b.length_m)


def test_csv_with_only_the_required_columns_takes_track_defaults(tmp_path):
    lines = ["frame_id,vehicle_id,local_x,local_y", "1,3,6.0,10.0", "2,3,6.0,14.0"]
    (track,) = read_ngsim(write_text(tmp_path, "i80.csv", lines)).tracks
    assert track.lane_id.tolist() == [0, 0]  # unknown
    assert (track.v_class, track.length_m) == (2, 4.5)


@pytest.mark.parametrize("chunk", [3, ngsim._SCAN_CHUNK_LINES])
def test_csv_whitespace_only_lines_are_skipped(tmp_path, monkeypatch, chunk):
    monkeypatch.setattr(ngsim, "_SCAN_CHUNK_LINES", chunk)
    rows = [native_row(1, f, 6.0, float(f), sep=",") for f in range(1, 11)]
    lines = [",".join(COLUMNS), *rows[:4], "  \t", *rows[4:]]
    (track,) = read_ngsim(write_text(tmp_path, "i80.csv", lines)).tracks
    np.testing.assert_allclose(track.y, np.arange(1, 11) * FT)


def test_location_column_selects_the_rows_of_the_road(tmp_path):
    # The full export puts every site in one file and vehicle ids repeat across sites.
    lines = [CSV_HEADER]
    lines += [csv_row(1, f, 6.0, 10.0 * f, location="i-80") for f in (1, 2, 3)]
    lines += [csv_row(1, f, 20.0, 500.0 + f, location="us-101") for f in (1, 2)]
    lines += [csv_row(1, f, 9.0, 7.0, location="lankershim") for f in (1, 2)]
    path = write_text(tmp_path, "Next_Generation_Simulation.csv", lines)
    (i80,) = read_ngsim(path).tracks  # the name has no '101': I-80
    assert len(i80) == 3
    (us101,) = read_ngsim(path, road=US101).tracks
    np.testing.assert_allclose(us101.x, np.full(2, 20.0 * FT))


def test_location_column_without_the_road_is_an_error(tmp_path):
    lines = [CSV_HEADER] + [csv_row(1, f, 6.0, f, location=loc) for loc in ("lankershim", "peachtree") for f in (1, 2)]
    path = write_text(tmp_path, "arterials.csv", lines)
    with pytest.raises(NgsimFormatError, match=r":1: Location holds lankershim, peachtree, none of them road i80"):
        read_ngsim(path)


def test_road_defaults_to_the_guess_from_the_file_name(tmp_path):
    lines = [native_row(1, f, 6.0, f) for f in (1, 2)]
    assert read_ngsim(write_text(tmp_path, "trajectories-0750am-0805am-us101.txt", lines)).road == US101
    assert read_ngsim(write_text(tmp_path, "trajectories-0400-0415.txt", lines)).road == I80
    assert read_ngsim(write_text(tmp_path, "x.txt", lines), road=US101).road == US101


GOOD = native_row(1, 1, 6.0, 10.0)
GOOD2 = native_row(1, 2, 6.0, 14.0)
HEADER = ",".join(COLUMNS)


def csv(*rows: str) -> list[str]:
    return [HEADER] + [r.replace(" ", ",") for r in rows]


BAD_FILES = [
    # (id, lines of the file, line number in the error, problem named)
    ("native-short-row", [GOOD, GOOD2, "1 3 100 0 6.0 18.0 0 0 15 6 2 40"], 3, "expected 18 columns, got 12"),
    ("native-long-row", [GOOD, GOOD + " 7"], 2, "expected 18 columns, got 19"),
    ("native-not-a-number", [GOOD, GOOD2.replace(" 6.0 ", " abc ", 1)], 2, "Local_X is not a number: 'abc'"),
    ("native-other-column", [GOOD, GOOD2.replace("6042000.5", "6042x")], 2, "Global_X is not a number: '6042x'"),
    ("native-frame-zero", [GOOD, native_row(1, 0, 6.0, 1.0)], 2, "Frame_ID must be a positive integer, got 0"),
    ("native-frame-fraction", [native_row(1, 1.5, 6.0, 1.0)], 1, "Frame_ID must be a positive integer, got 1.5"),
    ("native-vehicle-negative", [GOOD, native_row(-3, 2, 6.0, 1.0)], 2, "Vehicle_ID must be a positive integer"),
    ("native-lane-negative", [GOOD, native_row(1, 2, 6.0, 1.0, lane=-1)], 2, "Lane_ID must be a non-negative integer"),
    ("native-y-nan", [GOOD, native_row(1, 2, 6.0, "nan")], 2, "Local_Y must be a finite number, got nan"),
    ("native-after-blank-lines", [GOOD, "", "", native_row(1, 0, 6.0, 1.0)], 4, "Frame_ID must be a positive"),
    ("native-header-in-the-middle", [GOOD, HEADER.replace(",", " ")], 2, "Vehicle_ID is not a number"),
    ("empty", [], 1, "file is empty"),
    ("only-blank-lines", ["", "   ", ""], 1, "file is empty"),
    ("csv-missing-column", [HEADER.replace(",Local_Y", ""), "1,2"], 1, "header has no Local_Y column"),
    ("csv-missing-column-late", ["", HEADER.replace("Frame_ID,", "")], 2, "header has no Frame_ID column"),
    ("csv-duplicate-column", [HEADER + ",local_x"], 1, "column local_x appears twice in the header"),
    ("csv-header-only", [HEADER], 1, "header row but no data rows"),
    ("csv-short-row", [*csv(GOOD), GOOD.replace(" ", ",", 16)], 3, "expected 18 columns (as in the header), got 17"),
    ("csv-not-a-number", [*csv(GOOD), GOOD2.replace(" 6.0 ", " abc ", 1).replace(" ", ",")], 3, "Local_X is not"),
    ("csv-empty-field", [*csv(GOOD), GOOD2.replace(" 6.0 ", "  ", 1).replace(" ", ",")], 3, "Local_X is not"),
    ("csv-unbalanced-quote", [*csv(GOOD, GOOD2), GOOD2.replace(" 6.0 ", ' "6.0 ', 1).replace(" ", ",")], 4, "quote"),
    ("csv-frame-zero", [*csv(GOOD, native_row(1, 0, 6.0, 1.0))], 3, "Frame_ID must be a positive integer"),
    # A whitespace-only line makes numpy refuse the CSV, so the scan reads it and numbers the rows.
    ("csv-scanned-frame-zero", [*csv(GOOD, GOOD2), " ", *csv(native_row(1, 0, 6, 1))[1:]], 5, "Frame_ID must be"),
]


@pytest.mark.parametrize("chunk", [2, ngsim._SCAN_CHUNK_LINES], ids=["chunks-of-2", "one-chunk"])
@pytest.mark.parametrize("lines, line, problem", [c[1:] for c in BAD_FILES], ids=[c[0] for c in BAD_FILES])
def test_bad_files_name_the_file_the_line_and_the_problem(tmp_path, monkeypatch, chunk, lines, line, problem):
    monkeypatch.setattr(ngsim, "_SCAN_CHUNK_LINES", chunk)  # the scan hands numpy this many lines at once
    path = tmp_path / "bad.txt"
    path.write_text("\n".join(lines) + ("\n" if lines else ""), encoding="utf-8")
    with pytest.raises(NgsimFormatError) as caught:
        read_ngsim(path)
    message = str(caught.value)
    assert message.startswith(f"{path}:{line}: "), message
    assert problem in message, message
    assert "\n" not in message
    assert (caught.value.path, caught.value.line) == (str(path), line)


def test_bytes_that_are_not_utf8_are_reported_with_their_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_bytes((GOOD + "\n" + GOOD2 + "\n").encode() + b"1 3 \xff\xfe\n")
    with pytest.raises(NgsimFormatError, match=r"bad\.txt:3: not UTF-8 text"):
        read_ngsim(path)


def test_format_error_is_a_value_error():
    assert issubclass(NgsimFormatError, ValueError)


# ---------------------------------------------------------------------------------------------
# Writing


def sample_recording() -> Recording:
    rng = np.random.default_rng(3)
    t = np.arange(60)
    tracks = [
        # Vehicle 12 was lost for 5 frames: two segments, written under one id.
        Track(12, 100, 5.5 + 0.01 * rng.normal(size=60), 20.0 * 0.1 * t, np.full(60, 2), 2, 4.3, 0),
        Track(12, 165, np.full(30, 9.1), 140.0 + 2.0 * np.arange(30), np.full(30, 3), 2, 4.3, 1),
        Track(3, 1, np.linspace(2.0, 5.6, 45), 0.5 * np.arange(45) ** 1.5, np.r_[[1] * 20, [2] * 25], 3, 16.0),
        Track(8, 7, np.full(2, 24.0), np.array([1.0, 2.0]), np.array([7, 7]), 1, 2.1),
    ]
    return Recording("memory", I80, tracks)


@pytest.mark.parametrize("fmt", ["native", "csv"])
def test_round_trip_gives_the_same_tracks(tmp_path, fmt):
    recording = sample_recording()
    path = tmp_path / f"twin.{fmt}"
    write_ngsim(recording, path, fmt=fmt)
    back = read_ngsim(path)
    assert back.road == I80
    expected, got = by_key(recording), by_key(back)
    assert sorted(got) == sorted(expected) == ["12", "12.1", "3", "8"]
    for key, a in expected.items():
        b = got[key]
        assert (b.vehicle_id, b.first_frame, b.segment, b.v_class) == (
            a.vehicle_id,
            a.first_frame,
            a.segment,
            a.v_class,
        )
        # 3 decimals of a foot: within 0.0005 ft = 0.15 mm.
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=2e-4)
        np.testing.assert_allclose(b.y, a.y, rtol=0, atol=2e-4)
        np.testing.assert_array_equal(b.lane_id, a.lane_id)
        assert b.length_m == pytest.approx(a.length_m, abs=2e-4)


def test_written_columns_follow_ngsim(tmp_path):
    speed = 20.0  # m/s
    track = Track(5, 11, np.full(4, 3.0), 10.0 + speed * 0.1 * np.arange(4), np.full(4, 2), 2, 4.572)
    later = Track(5, 20, np.full(2, 3.0), np.array([30.0, 32.0]), np.full(2, 2), 2, 4.572, 1)
    path = tmp_path / "one.txt"
    write_ngsim(Recording("memory", I80, [later, track]), path)
    rows = np.loadtxt(path, ndmin=2)
    assert rows.shape == (6, 18)
    col = {name: rows[:, i] for i, name in enumerate(COLUMNS)}
    assert col["Frame_ID"].tolist() == [11, 12, 13, 14, 20, 21]  # by frame, whatever the track order
    assert set(col["Vehicle_ID"]) == {5}
    assert set(col["Total_Frames"]) == {6}  # rows of the vehicle, both segments together
    np.testing.assert_array_equal(col["Global_Time"], GLOBAL_TIME_EPOCH_MS + 100 * col["Frame_ID"])
    np.testing.assert_allclose(col["Local_X"], 3.0 / FT, atol=1e-3)
    np.testing.assert_array_equal(col["Global_X"], col["Local_X"])
    np.testing.assert_array_equal(col["Global_Y"], col["Local_Y"])
    np.testing.assert_allclose(col["v_Length"], 15.0, atol=1e-3)
    np.testing.assert_allclose(col["v_Vel"][:4], speed / FT, atol=1e-3)  # 65.617 ft/s
    np.testing.assert_allclose(col["v_Acc"][:4], 0.0, atol=1e-2)
    for name in ("Preceding", "Following", "Space_Headway", "Time_Headway"):
        assert set(col[name]) == {0}


def test_csv_output_has_the_header_row(tmp_path):
    path = tmp_path / "one.csv"
    write_ngsim(sample_recording(), path, fmt="csv")
    assert path.read_text().splitlines()[0] == ",".join(COLUMNS)


BAD_TRACKS = [
    ("nan-x", Track(2, 1, np.array([1.0, np.nan]), np.array([0.0, 1.0]), np.array([1, 1])), "x is not finite"),
    ("lengths", Track(2, 1, np.zeros(3), np.zeros(2), np.ones(3, int)), "must be (T,) arrays of one length"),
    ("frame-zero", Track(2, 0, np.zeros(2), np.zeros(2), np.ones(2, int)), "first_frame must be >= 1"),
    ("vehicle-zero", Track(0, 1, np.zeros(2), np.zeros(2), np.ones(2, int)), "vehicle ids are positive"),
    ("overlap", Track(1, 5, np.zeros(2), np.zeros(2), np.ones(2, int), segment=1), "overlaps the frames"),
]


@pytest.mark.parametrize("fmt", ["native", "csv"])
@pytest.mark.parametrize("bad, problem", [c[1:] for c in BAD_TRACKS], ids=[c[0] for c in BAD_TRACKS])
def test_a_failed_write_leaves_no_file_and_no_temporary(tmp_path, fmt, bad, problem):
    good = Track(1, 1, np.full(10, 2.0), np.arange(10.0), np.ones(10, int))
    path = tmp_path / "out.txt"
    with pytest.raises(ValueError) as caught:
        write_ngsim(Recording("memory", I80, [good, bad]), path, fmt=fmt)  # vehicle 1 is written first
    assert problem in str(caught.value)
    assert list(tmp_path.iterdir()) == []


def test_a_failed_write_keeps_the_previous_file(tmp_path):
    path = tmp_path / "out.txt"
    write_ngsim(sample_recording(), path)
    before = path.read_bytes()
    broken = Track(99, 1, np.zeros(3), np.zeros(2), np.ones(3, int))
    with pytest.raises(ValueError):
        write_ngsim(Recording("memory", I80, [*sample_recording().tracks, broken]), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_unknown_format_is_refused_before_writing(tmp_path):
    with pytest.raises(ValueError, match="fmt must be one of native, csv"):
        write_ngsim(sample_recording(), tmp_path / "out.txt", fmt="parquet")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# Roads


def test_known_roads_have_valid_12_ft_lanes_from_the_left_edge():
    for road in ROADS.values():
        markings = validate_markings(road.markings)
        assert markings[0] == 0.0
        np.testing.assert_allclose(np.diff(markings), 3.6576)
    assert len(I80.markings) == 8  # 6 lanes and the on-ramp / auxiliary lane
    assert len(US101.markings) == 8  # 5 lanes, the auxiliary lane and the ramps' band


@pytest.mark.parametrize("name, road", [("i80", I80), ("I-80", I80), ("US-101", US101), ("us101", US101)])
def test_road_named(name, road):
    assert road_named(name) is road


def test_unknown_road_name_is_a_clear_error():
    with pytest.raises(ValueError, match=r"unknown road 'a5'; known roads: i80, us101"):
        road_named("a5")


@pytest.mark.parametrize(
    "path, road",
    [
        ("data/trajectories-0750am-0805am_us101.txt", US101),
        ("US-101.csv", US101),
        ("data/trajectories-0400-0415.txt", I80),
        ("run101/i80.txt", I80),  # the file's name decides, not its directory
    ],
)
def test_guess_road_from_the_file_name(path, road):
    assert guess_road(path) is road


def test_valid_files_never_need_the_line_by_line_scan(tmp_path, monkeypatch):
    # The scan is the slow path, for errors only; a valid file of either layout must not reach it.
    def no_scan(path, layout):
        raise AssertionError(f"{path} fell back to the line-by-line scan")

    monkeypatch.setattr(ngsim, "_scan", no_scan)
    native = write_text(tmp_path, "a.txt", ["", native_row(1, 1, 6.0, 1.0), native_row(1, 2, 6.0, 2.0)])
    export = write_text(tmp_path, "b.csv", [CSV_HEADER] + [csv_row(9, f, 30.0, 1200.0 + f) for f in (1, 2)])
    write_ngsim(sample_recording(), tmp_path / "c.csv", fmt="csv")
    for path in (native, export, tmp_path / "c.csv"):
        assert read_ngsim(path).tracks
