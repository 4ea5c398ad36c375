"""Lane-change labels, windows, splits and statistics on hand-made tracks with known answers."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import types

import numpy as np
import pytest

from app.core.contract import DT_S, HISTORY_STEPS, HORIZON_STEPS, KEEP, LEFT, RIGHT
from app.core.features import current_lane_of, smooth_tracks
from training.data.labels import find_all_lane_changes, find_lane_changes
from training.data.roads import I80
from training.data.stats import dataset_statistics, format_statistics
from training.data.tracks import Recording, Road, Track
from training.data.windows import (
    WindowConfig,
    WindowSet,
    build_event_windows,
    build_windows,
    split_by_vehicle,
    split_like,
    vehicle_uids,
)

LANE_W = 3.66  # m, I-80's 12 ft lanes
MARKINGS = tuple(float(m) for m in np.arange(7) * LANE_W)  # 6 lanes, lane 0 leftmost
ROAD = Road("test-6-lanes", MARKINGS)
SPEED = 25.0  # m/s, constant longitudinal speed of every hand-made track
RAMP_START_S = 10.05  # s; off the 0.1 s grid so no window ends exactly on the crossing
RAMP_S = 4.0  # s, duration of the lateral move
CROSSING_S = RAMP_START_S + RAMP_S / 2  # the cosine ramp is half-way, on the line, at its middle


def centre(lane: int) -> float:
    return (lane + 0.5) * LANE_W


def make_track(
    x: np.ndarray, vehicle_id: int = 1, first_frame: int = 1000, segment: int = 0, speed: float = SPEED
) -> Track:
    t = np.arange(x.shape[0]) * DT_S
    return Track(
        vehicle_id=vehicle_id,
        first_frame=first_frame,
        x=np.asarray(x, dtype=np.float64),
        y=speed * t,
        lane_id=np.zeros(x.shape[0], dtype=np.int64),
        segment=segment,
    )


def straight_x(steps: int = 300, lane: int = 2, noise_m: float = 0.0, seed: int = 0) -> np.ndarray:
    x = np.full(steps, centre(lane))
    return x + np.random.default_rng(seed).normal(0.0, noise_m, steps) if noise_m else x


def lane_change_x(
    direction: int,
    steps: int = 300,
    lane: int = 2,
    noise_m: float = 0.0,
    seed: int = 0,
    start_s: float = RAMP_START_S,
) -> np.ndarray:
    """One lane width over RAMP_S as a cosine ramp, towards smaller x for LEFT."""
    t = np.arange(steps) * DT_S
    s = np.clip((t - start_s) / RAMP_S, 0.0, 1.0)
    sign = -1.0 if direction == LEFT else 1.0
    x = centre(lane) + sign * LANE_W * 0.5 * (1.0 - np.cos(np.pi * s))
    return x + np.random.default_rng(seed).normal(0.0, noise_m, steps) if noise_m else x


def recording(tracks: list[Track], source: str = "hand-made") -> Recording:
    return Recording(source=source, road=ROAD, tracks=tracks)


# ----------------------------------------------------------------------------------------------
# Events


@pytest.mark.parametrize("noise_m", [0.0, 0.2, 0.3])
def test_straight_track_has_no_events(noise_m):
    assert find_lane_changes(make_track(straight_x(noise_m=noise_m, seed=5)), MARKINGS) == []


@pytest.mark.parametrize("direction, to_lane", [(LEFT, 1), (RIGHT, 3)])
def test_scripted_lane_change_gives_one_event_at_the_analytic_crossing(direction, to_lane):
    events = find_lane_changes(make_track(lane_change_x(direction), vehicle_id=831), MARKINGS, track_index=4)
    assert len(events) == 1
    e = events[0]
    assert (e.direction, e.from_lane, e.to_lane) == (direction, 2, to_lane)
    assert (e.vehicle_id, e.track_key, e.track_index) == (831, "831", 4)
    assert abs(e.crossing_time_s - CROSSING_S) < 0.1
    # crossing_index is the first step on the new side of the line
    assert (e.crossing_index - 1) * DT_S < e.crossing_time_s <= e.crossing_index * DT_S
    assert e.marking_index == max(2, to_lane)


@pytest.mark.parametrize("direction", [LEFT, RIGHT])
@pytest.mark.parametrize("seed", range(8))
def test_noisy_lane_change_still_gives_exactly_one_event(direction, seed):
    x = lane_change_x(direction, noise_m=0.2, seed=seed)
    events = find_lane_changes(make_track(x), MARKINGS)
    assert len(events) == 1
    assert events[0].direction == direction
    assert abs(events[0].crossing_time_s - CROSSING_S) < 0.1


def test_hovering_on_the_line_before_completing_is_one_event():
    # Drift to the line, wander around it for 4 s with 0.25 m of noise, then complete the change.
    rng = np.random.default_rng(11)
    line = MARKINGS[3]
    x = np.concatenate(
        [
            np.linspace(centre(2), line, 40),
            line + rng.normal(0.0, 0.25, 40),
            np.linspace(line, centre(3), 30),
            np.full(120, centre(3)),
        ]
    )
    x[:80] += rng.normal(0.0, 0.1, 80)
    events = find_lane_changes(make_track(x), MARKINGS)
    assert [(e.from_lane, e.to_lane, e.direction) for e in events] == [(2, 3, RIGHT)]
    assert 4.0 <= events[0].crossing_time_s <= 8.5


def test_aborted_change_is_no_event():
    # 0.8 m into the next lane for half a second, then back: never settled there.
    t = np.arange(300) * DT_S
    bump = np.clip(1.0 - np.abs(t - 12.0) / 1.5, 0.0, 1.0)  # triangle, peak at 12 s
    x = centre(2) + (LANE_W / 2 + 0.8) * bump
    assert find_lane_changes(make_track(x), MARKINGS) == []


def test_double_change_is_two_events_in_order():
    t = np.arange(300) * DT_S
    s = np.clip((t - 10.0) / 6.0, 0.0, 1.0)
    x = centre(3) - 2 * LANE_W * 0.5 * (1.0 - np.cos(np.pi * s))  # lane 3 to lane 1 in 6 s
    events = find_lane_changes(make_track(x), MARKINGS)
    assert [(e.from_lane, e.to_lane, e.direction) for e in events] == [(3, 2, LEFT), (2, 1, LEFT)]
    assert events[0].crossing_time_s < events[1].crossing_time_s


def test_change_at_the_track_end_is_not_an_event():
    # The track ends 0.5 s after the crossing: the new lane is never confirmed.
    x = lane_change_x(RIGHT, steps=int((CROSSING_S + 0.5) / DT_S))
    assert find_lane_changes(make_track(x), MARKINGS) == []


def test_events_of_many_recordings_carry_their_indices():
    recs = [
        recording([make_track(straight_x()), make_track(lane_change_x(LEFT), vehicle_id=2)], "a"),
        recording([make_track(lane_change_x(RIGHT), vehicle_id=3)], "b"),
    ]
    events = find_all_lane_changes(recs)
    assert [(e.recording_index, e.track_index, e.vehicle_id, e.direction) for e in events] == [
        (0, 1, 2, LEFT),
        (1, 0, 3, RIGHT),
    ]


# ----------------------------------------------------------------------------------------------
# Windows


def test_straight_track_gives_only_keep_windows():
    track = make_track(straight_x(steps=300, lane=4))
    windows = build_windows([recording([track])])
    # last observed index from 49 while index + 50 <= 299: 49, 59, ..., 249
    assert len(windows) == 21
    assert np.all(windows.intention == KEEP)
    assert np.all(windows.current_lane == 4) and np.all(windows.target_lane == 4)
    assert np.all(np.isnan(windows.time_to_crossing_s)) and np.all(windows.event_id == -1)


def test_windows_are_complete_slices_of_one_track():
    x = straight_x(steps=137, noise_m=0.2)
    track = make_track(x, vehicle_id=9, first_frame=500)
    windows = build_windows([recording([track])], WindowConfig(stride_steps=7))
    ends = 49 + 7 * np.arange(len(windows))
    assert ends[-1] + HORIZON_STEPS <= 136 < ends[-1] + 7 + HORIZON_STEPS
    for w, end in enumerate(ends):
        np.testing.assert_array_equal(windows.x_hist[w], x[end - HISTORY_STEPS + 1 : end + 1])
        np.testing.assert_array_equal(windows.x_fut[w], x[end + 1 : end + 1 + HORIZON_STEPS])
        np.testing.assert_array_equal(windows.y_fut[w], track.y[end + 1 : end + 1 + HORIZON_STEPS])
    np.testing.assert_array_equal(windows.end_frame, 500 + ends)
    assert set(windows.vehicle_key) == {"9"}


@pytest.mark.parametrize("steps, expected", [(99, 0), (100, 1), (109, 1), (110, 2)])
def test_short_tracks_give_only_complete_windows(steps, expected):
    assert len(build_windows([recording([make_track(straight_x(steps=steps))])])) == expected


def test_current_lane_is_what_the_service_computes():
    x = lane_change_x(RIGHT, noise_m=0.3, seed=2)
    windows = build_windows([recording([make_track(x)])], WindowConfig(stride_steps=1))
    served = current_lane_of(smooth_tracks(windows.x_hist, windows.y_hist), np.asarray(MARKINGS))
    np.testing.assert_array_equal(windows.current_lane, served)


@pytest.mark.parametrize("direction, to_lane", [(LEFT, 1), (RIGHT, 3)])
@pytest.mark.parametrize(
    "t_last, expected",
    [
        (CROSSING_S - 3.05, "keep"),  # just outside anticipation_s
        (CROSSING_S - 2.95, "change"),  # just inside
        (CROSSING_S - 0.05, "change"),  # the last step before the crossing
        (CROSSING_S + 0.05, "keep"),  # in the new lane: keep
        (CROSSING_S - 6.05, "keep"),
    ],
)
def test_windows_are_labelled_by_the_anticipation_rule(direction, to_lane, t_last, expected):
    config = WindowConfig(stride_steps=1, label_from_manoeuvre_start=False)  # the fixed lead alone
    windows = build_windows([recording([make_track(lane_change_x(direction))])], config)
    w = int(np.flatnonzero(windows.end_frame == 1000 + round(t_last / DT_S))[0])
    if expected == "change":
        assert windows.intention[w] == direction
        assert (windows.current_lane[w], windows.target_lane[w]) == (2, to_lane)
        assert windows.event_id[w] == 0
        assert windows.time_to_crossing_s[w] == pytest.approx(CROSSING_S - t_last, abs=1e-6)
    else:
        assert windows.intention[w] == KEEP
        assert windows.target_lane[w] == windows.current_lane[w]


def test_default_stride_windows_follow_the_rule():
    track = make_track(lane_change_x(LEFT))
    windows = build_windows([recording([track])])
    event = find_lane_changes(track, MARKINGS)[0]
    crossing_s = event.crossing_time_s
    t_last = (windows.end_frame - track.first_frame) * DT_S
    dt = crossing_s - t_last
    expected = np.where((dt > 0) & (dt <= min(3.0, event.lead_s)), LEFT, KEEP)
    np.testing.assert_array_equal(windows.intention, expected)
    assert windows.class_counts() == {"keep": len(windows) - 2, "left": 2, "right": 0}
    # the next crossing within the 5 s horizon, NaN otherwise
    within = (dt > 0) & (dt <= 5.0)
    np.testing.assert_allclose(windows.time_to_crossing_s[within], dt[within])
    assert np.all(np.isnan(windows.time_to_crossing_s[~within]))
    np.testing.assert_array_equal(windows.event_id, np.where(within, 0, -1))
    np.testing.assert_array_equal(windows.event_direction, np.where(within, LEFT, -1))


def test_anticipation_is_configurable():
    track = make_track(lane_change_x(RIGHT))
    windows = build_windows([recording([track])], WindowConfig(stride_steps=1, anticipation_s=1.5))
    dt = CROSSING_S - (windows.end_frame - track.first_frame) * DT_S
    assert np.all(windows.intention[(dt > 0) & (dt <= 1.45)] == RIGHT)
    assert np.all(windows.intention[dt > 1.55] == KEEP)


def test_noisy_lane_change_windows_carry_the_change():
    track = make_track(lane_change_x(RIGHT, noise_m=0.2, seed=4))
    windows = build_windows([recording([track])], WindowConfig(stride_steps=1))
    labelled = windows.intention == RIGHT
    (event,) = find_lane_changes(track, MARKINGS)
    # 0.1 s windows over the manoeuvre's lead (about 2 s); a step or two can move at the crossing
    expected = round(event.lead_s / DT_S)
    assert 17 <= expected <= 24 and expected - 2 <= labelled.sum() <= expected + 2
    assert np.all(windows.target_lane[labelled] == 3)


def test_event_windows_cover_the_five_seconds_before_each_crossing():
    tracks = [make_track(lane_change_x(LEFT), 1), make_track(lane_change_x(RIGHT), 2)]
    recs = [recording(tracks)]
    events = find_all_lane_changes(recs)
    windows = build_event_windows(recs, events)
    assert len(windows) == 2 * 50
    for e, event in enumerate(events):
        rows = windows.event_id == e
        ttc = np.sort(windows.time_to_crossing_s[rows])
        np.testing.assert_allclose(ttc, 0.05 + 0.1 * np.arange(50), atol=1e-6)
        assert np.all(windows.event_direction[rows] == event.direction)
        labels = windows.intention[rows]
        lead_s = min(3.0, event.lead_s)
        assert np.all(labels[windows.time_to_crossing_s[rows] <= lead_s] == event.direction)
        assert np.all(labels[windows.time_to_crossing_s[rows] > lead_s] == KEEP)
    assert windows.meta["kind"] == "event"


def test_event_windows_need_a_full_history():
    # Crossing at 3 s: the first complete window ends at 4.9 s, after it.
    x = lane_change_x(RIGHT, start_s=1.05)
    events = find_lane_changes(make_track(x), MARKINGS)
    assert len(events) == 1
    assert len(build_event_windows([recording([make_track(x)])], events)) == 0


def test_off_road_windows_are_dropped():
    x = straight_x(steps=200, lane=0)
    x[150:] = MARKINGS[0] - 2.0  # 2 m left of the road edge
    windows = build_windows([recording([make_track(x)])])
    # 11 windows end at 49, 59, ..., 149; those ending after 99 see the excursion in their future
    assert len(windows) == 6
    assert windows.meta["windows_off_road_dropped"] == 5


# ----------------------------------------------------------------------------------------------
# Splits, persistence


def many_vehicles(n: int = 60) -> list[Recording]:
    """Two recordings; vehicle ids repeat between them, and some vehicles have two pieces."""
    recs = []
    for r in range(2):
        tracks = []
        for v in range(n):
            kind = (v + r) % 3
            x = straight_x(noise_m=0.1, seed=v) if kind == 0 else lane_change_x(LEFT if kind == 1 else RIGHT)
            tracks.append(make_track(x, vehicle_id=v + 1))
            if v % 7 == 0:  # a second piece of the same vehicle after a gap
                piece = make_track(straight_x(steps=150), vehicle_id=v + 1, first_frame=2000, segment=1)
                tracks.append(piece)
        recs.append(recording(tracks, source=f"file-{r}"))
    return recs


def test_split_has_no_vehicle_in_two_splits_and_is_reproducible():
    windows = build_windows(many_vehicles())
    splits = split_by_vehicle(windows, seed=3)
    assert list(splits) == ["train", "val", "test"]
    vehicles = {name: set(vehicle_uids(part).tolist()) for name, part in splits.items()}
    assert not vehicles["train"] & vehicles["val"]
    assert not vehicles["train"] & vehicles["test"]
    assert not vehicles["val"] & vehicles["test"]
    assert sum(len(p) for p in splits.values()) == len(windows)
    assert [len(v) for v in vehicles.values()] == [84, 12, 24]  # 120 vehicles, 70 / 10 / 20 %
    # same seed, shuffled windows: same vehicles in each split
    shuffled = windows.subset(np.random.default_rng(1).permutation(len(windows)))
    again = split_by_vehicle(shuffled, seed=3)
    for name in splits:
        assert set(vehicle_uids(again[name]).tolist()) == vehicles[name]
    other = split_by_vehicle(windows, seed=4)
    assert set(vehicle_uids(other["test"]).tolist()) != vehicles["test"]


def test_pieces_of_one_vehicle_stay_together_and_event_windows_follow():
    recs = many_vehicles()
    events = find_all_lane_changes(recs)
    splits = split_by_vehicle(build_windows(recs, events=events))
    homes: dict[tuple[int, str], set[str]] = {}  # (recording, vehicle) -> splits its pieces are in
    for name, part in splits.items():
        for r, key in zip(part.recording_index, part.vehicle_key, strict=True):
            homes.setdefault((int(r), key.split(".")[0]), set()).add(name)
    assert any(key.endswith(".1") for part in splits.values() for key in part.vehicle_key)
    assert all(len(names) == 1 for names in homes.values())
    event_splits = split_like(build_event_windows(recs, events), splits)
    for name, part in event_splits.items():
        assert set(vehicle_uids(part).tolist()) <= set(vehicle_uids(splits[name]).tolist())


@pytest.mark.parametrize("fractions", [(0.7, 0.1), (0.7, 0.2, 0.2), (1.2, -0.2, 0.0)])
def test_bad_fractions_are_refused(fractions):
    with pytest.raises(ValueError, match="fractions"):
        split_by_vehicle(build_windows([recording([make_track(straight_x())])]), fractions=fractions)


def assert_same(a: WindowSet, b: WindowSet) -> None:
    for f in dataclasses.fields(WindowSet):
        if f.name not in ("roads", "sources", "meta"):
            # assert_array_equal counts NaN == NaN, as time_to_crossing_s needs
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)
    assert len(a.roads) == len(b.roads)
    for ra, rb in zip(a.roads, b.roads, strict=True):
        np.testing.assert_array_equal(ra, rb)
    assert a.sources == b.sources


def test_save_load_round_trip(tmp_path):
    windows = build_windows(many_vehicles(10))
    path = windows.save(tmp_path / "sub" / "windows.npz")
    loaded = WindowSet.load(path)
    assert_same(windows, loaded)
    assert loaded.meta == json.loads(json.dumps(windows.meta))
    assert loaded.vehicle_key.dtype.kind == "U"
    assert [p.name for p in path.parent.iterdir()] == ["windows.npz"]  # no temporary left behind
    empty = WindowSet.empty()
    empty.save(tmp_path / "empty.npz")
    assert len(WindowSet.load(tmp_path / "empty.npz")) == 0


def test_subset_and_concatenate_give_back_the_set():
    windows = build_windows(many_vehicles(10))
    splits = split_by_vehicle(windows)
    joined = WindowSet.concatenate(list(splits.values()))
    order = np.lexsort((joined.end_frame, joined.track_index, joined.recording_index))
    assert_same(joined.subset(order), windows)
    # sets built from different recordings keep their recordings apart
    a = build_windows([recording([make_track(straight_x(), vehicle_id=1)], "x")])
    b = build_windows([recording([make_track(straight_x(), vehicle_id=1)], "y")])
    both = WindowSet.concatenate([a, b])
    assert both.sources == ["x", "y"] and len(both.roads) == 1
    assert np.unique(vehicle_uids(both)).size == 2


# ----------------------------------------------------------------------------------------------
# Statistics and the command line


def test_statistics_counts():
    tracks = [
        make_track(straight_x(steps=301), vehicle_id=1, first_frame=0),
        make_track(lane_change_x(LEFT, steps=301), vehicle_id=2, first_frame=100),
        make_track(lane_change_x(RIGHT, steps=301), vehicle_id=3, first_frame=200),
        make_track(lane_change_x(RIGHT, steps=301), vehicle_id=4, first_frame=300),
        make_track(straight_x(steps=101), vehicle_id=4, first_frame=700, segment=1),
    ]
    recs = [recording(tracks)]
    events = find_all_lane_changes(recs)
    windows = build_windows(recs, events=events)
    stats = dataset_statistics(recs, windows, events)
    assert stats["vehicles"] == 4 and stats["tracks"] == 5
    assert stats["lane_changes"] == {"total": 3, "left": 1, "right": 2, "vehicles": 3}
    # 21 windows for each 301-step track, 1 for the 101-step piece; 2 per change are labelled
    # (1 s stride over the manoeuvre's 1.95 s lead)
    assert stats["windows"] == 85
    assert stats["per_class"] == {"keep": 79, "left": 2, "right": 4}
    assert stats["mean_speed_mps"] == pytest.approx(SPEED)
    assert stats["duration_s"] == pytest.approx(80.1)  # frames 0 .. 800
    splits = split_by_vehicle(windows)
    by_split = dataset_statistics(recs, splits, events)
    assert by_split["per_class"] == stats["per_class"]
    assert sum(s["vehicles"] for s in by_split["splits"].values()) == 4
    text = format_statistics(by_split)
    assert "lane changes    3 (left 1, right 2" in text and "train" in text
    json.dumps(by_split)  # JSON-ready


def test_dataset_command_writes_splits_and_statistics(tmp_path, monkeypatch, capsys):
    recs = many_vehicles(20)
    read = []

    def fake_read_ngsim(path, road=None):
        read.append((path, road))
        return recs[len(read) - 1]

    # The colleague's reader is stood in for: this test is about what the command does with it.
    fake = types.ModuleType("training.data.ngsim")
    fake.read_ngsim = fake_read_ngsim
    monkeypatch.setitem(sys.modules, "training.data.ngsim", fake)
    from training.data import cli

    parser = argparse.ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args(["--data", "a.txt", "b.csv", "--road", "i80", "--out", str(tmp_path / "out")])
    assert cli.run(args) == 0
    assert read == [("a.txt", I80), ("b.csv", I80)]
    out = tmp_path / "out"
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        ["events.json", "stats.json"]
        + [f"{kind}_{s}.npz" for kind in ("windows", "event_windows") for s in ("train", "val", "test")]
    )
    stats = json.loads((out / "stats.json").read_text())
    train = WindowSet.load(out / "windows_train.npz")
    assert stats["splits"]["train"]["windows"] == len(train)
    assert train.meta["split"] == "train"
    events = json.loads((out / "events.json").read_text())
    assert len(events) == stats["lane_changes"]["total"] > 0
    assert "lane changes" in capsys.readouterr().out


def test_dataset_command_reports_bad_input(tmp_path, monkeypatch, capsys):
    def failing_reader(path, road=None):
        raise ValueError(f"{path}:3: expected 18 columns, got 4")

    fake = types.ModuleType("training.data.ngsim")
    fake.read_ngsim = failing_reader
    monkeypatch.setitem(sys.modules, "training.data.ngsim", fake)
    from training.data import cli

    parser = argparse.ArgumentParser()
    cli.configure(parser)
    assert cli.run(parser.parse_args(["--data", "bad.txt", "--out", str(tmp_path / "o")])) == 2
    assert "bad.txt:3" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# The manoeuvre's start (labels rule 5) and the labels it cuts -----------------------------------

HALF_RAMP_S = RAMP_S / 2  # the cosine ramp starts moving this long before it crosses the line


@pytest.mark.parametrize("direction", [LEFT, RIGHT])
@pytest.mark.parametrize("noise_m, seed", [(0.0, 0), (0.1, 3), (0.2, 3), (0.2, 7)])
def test_the_manoeuvre_starts_where_the_ramp_does(direction, noise_m, seed):
    # Analytically the ramp's speed reaches 0.2 m/s 0.18 s after it starts, 1.82 s before the
    # crossing; the smoothing spreads the onset by a few tenths either way.
    track = make_track(lane_change_x(direction, noise_m=noise_m, seed=seed))
    (event,) = find_lane_changes(track, MARKINGS)
    assert HALF_RAMP_S - 0.45 <= event.lead_s <= HALF_RAMP_S + 0.3


def test_a_slow_manoeuvre_has_a_long_lead_and_a_lane_keeper_none():
    t = np.arange(400) * DT_S
    s = np.clip((t - 10.05) / 12.0, 0.0, 1.0)  # 12 s to move one lane: about 0.3-0.5 m/s for most of it
    (event,) = find_lane_changes(make_track(centre(2) + LANE_W * 0.5 * (1.0 - np.cos(np.pi * s))), MARKINGS)
    assert event.lead_s > 3.0
    assert find_lane_changes(make_track(straight_x()), MARKINGS) == []


@pytest.mark.parametrize("direction", [LEFT, RIGHT])
def test_windows_before_the_manoeuvre_starts_are_keep(direction):
    track = make_track(lane_change_x(direction))
    (event,) = find_lane_changes(track, MARKINGS)
    windows = build_windows([recording([track])], WindowConfig(stride_steps=1))
    dt = event.crossing_time_s - (windows.end_frame - track.first_frame) * DT_S
    changed = windows.intention == direction
    # Exactly the windows from the manoeuvre's start to the crossing carry the change ...
    np.testing.assert_array_equal(changed, (dt > 0) & (dt <= event.lead_s + 1e-9))
    # ... so one ending 2.5 s before the crossing, within the fixed 3 s but before the ramp, is keep.
    assert windows.intention[np.argmin(np.abs(dt - 2.5))] == KEEP


def test_the_fixed_lead_still_caps_a_slow_manoeuvre():
    t = np.arange(400) * DT_S
    s = np.clip((t - 10.05) / 12.0, 0.0, 1.0)
    track = make_track(centre(2) + LANE_W * 0.5 * (1.0 - np.cos(np.pi * s)))
    (event,) = find_lane_changes(track, MARKINGS)
    windows = build_windows([recording([track])], WindowConfig(stride_steps=1))
    dt = event.crossing_time_s - (windows.end_frame - track.first_frame) * DT_S
    np.testing.assert_array_equal(windows.intention == RIGHT, (dt > 0) & (dt <= 3.0 + 1e-9))
