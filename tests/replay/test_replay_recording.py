"""The replay's view of a recording (frames, windows, truth) and what the player sends, on tracks
made by hand."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest

from app.core.contract import HISTORY_STEPS
from replay.player import _is_track_error, frame_message, stream_url
from replay.recording import Playback, open_playback
from training.data.ngsim import write_ngsim
from training.data.roads import TWIN_MOTORWAY
from training.data.tracks import Recording, Track


def straight(vid: int, first_frame: int, steps: int, lane_x: float, y0: float, speed: float = 20.0) -> Track:
    """A vehicle at constant speed on a lane centre: x (T,) m constant, y (T,) m growing."""
    k = np.arange(steps)
    return Track(
        vehicle_id=vid,
        first_frame=first_frame,
        x=np.full(steps, lane_x),
        y=y0 + speed * 0.1 * k,
        lane_id=np.ones(steps, dtype=np.int64),
    )


@pytest.fixture
def playback() -> Playback:
    # Track 1: frames 10..69; track 2: frames 30..39; nothing at 70..79; track 3: frames 80..149.
    recording = Recording(
        "hand.txt",
        TWIN_MOTORWAY,
        [straight(1, 10, 60, 1.875, 0.0), straight(2, 30, 10, 5.625, 50.0), straight(3, 80, 70, 9.375, 0.0)],
    )
    return Playback(recording, "front")


def test_every_step_is_one_frame_empty_ones_included(playback):
    assert (playback.start_frame, playback.end_frame, len(playback)) == (10, 150, 140)
    first = playback.frame_at(0)
    assert first.frame == 10 and first.tracks.tolist() == [0] and first.steps.tolist() == [0]
    both = playback.frame_at(25)  # frame 35
    assert both.tracks.tolist() == [0, 1] and both.steps.tolist() == [25, 5]
    np.testing.assert_allclose(both.y, [50.0, 60.0])
    assert playback.frame_at(65).tracks.size == 0  # frame 75: no vehicle in sight, still a frame
    assert playback.frame_at(139).frame == 149


def test_start_and_duration_cut_the_span(playback):
    recording = Recording("hand.txt", TWIN_MOTORWAY, playback.tracks)
    cut = Playback(recording, "front", start_s=2.0, duration_s=1.0)
    assert (cut.start_frame, cut.end_frame) == (30, 40)
    assert cut.frame_at(0).tracks.tolist() == [0, 1]
    with pytest.raises(ValueError, match="nothing to replay"):
        Playback(recording, "front", start_s=100.0)


def test_windows_are_the_last_history_steps_and_truth_knows_when_a_track_ends(playback):
    x, y = playback.windows(np.array([0]), 59)  # frame 59 is track 1's step 49: its first full window
    assert x.shape == (1, HISTORY_STEPS)
    np.testing.assert_allclose(y[0], 2.0 * np.arange(HISTORY_STEPS))
    with pytest.raises(ValueError, match="without 50 steps"):
        playback.windows(np.array([0]), 58)
    tx, ty, known = playback.truth(np.array([0, 2]), np.array([60, 69, 70]))
    assert known.tolist() == [[True, True, False], [False, False, False]]  # track 1 ends at frame 69
    np.testing.assert_allclose(ty[0, :2], [100.0, 118.0])
    assert np.isnan(tx[0, 2]) and np.isnan(tx[1]).all()


def test_the_truth_stops_at_the_end_of_the_replayed_span(playback):
    recording = Recording("hand.txt", TWIN_MOTORWAY, playback.tracks)
    cut = Playback(recording, "front", duration_s=5.5)  # frames 10..64
    _, _, known = cut.truth(np.array([0]), np.array([64, 65]))
    assert known.tolist() == [[True, False]]


def test_a_frame_message_is_a_stream_frame_with_the_road_once(playback):
    first = json.loads(frame_message(playback, playback.frame_at(25), with_road=True))
    assert first == {
        "t": 3.5,
        "tracks": [{"track_id": "1", "x": 1.875, "y": 50.0}, {"track_id": "2", "x": 5.625, "y": 60.0}],
        "lane_markings": [0.0, 3.75, 7.5, 11.25],
    }
    assert "lane_markings" not in json.loads(frame_message(playback, playback.frame_at(26), with_road=False))


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("http://127.0.0.1:8000", "ws://127.0.0.1:8000/v1/stream"),
        ("http://host:9/", "ws://host:9/v1/stream"),
        ("https://example.org", "wss://example.org/v1/stream"),
    ],
)
def test_the_stream_url_of_a_service(url, expected):
    assert stream_url(url) == expected


def test_a_service_url_must_be_http():
    with pytest.raises(ValueError, match="http"):
        stream_url("ws://127.0.0.1:8000")


@pytest.mark.parametrize(
    ("error", "per_track"),
    [
        ({"code": "invalid_input", "field": "tracks[3].x", "track_id": "9"}, True),
        ({"code": "too_many_tracks", "field": "tracks[3]", "track_id": "9"}, True),
        ({"code": "invalid_input", "field": "tracks[3].track_id", "track_id": "9"}, False),  # duplicate id
        ({"code": "out_of_order", "field": "t", "track_id": None}, False),
        ({"code": "overloaded", "field": None, "track_id": None}, False),
    ],
)
def test_per_track_errors_are_told_from_frame_errors(error, per_track):
    assert _is_track_error(error) is per_track


def test_where_a_box_sits_on_its_position_is_the_readers_word(tmp_path, monkeypatch):
    # NGSIM positions are the front bumper's centre, highD's the box's centre (training/data/readers.py).
    tracks = [straight(1, 1, 60, 1.875, 0.0)]
    write_ngsim(Recording("hand.txt", TWIN_MOTORWAY, tracks), tmp_path / "hand.txt")
    # A stand-in highD reader: this test is about which reader's word the playback takes.
    highd = types.ModuleType("training.data.highd")
    highd.is_highd = lambda path: str(path).endswith("_tracks.csv")
    highd.recording_prefixes = lambda directory: []
    highd.read_highd = lambda path: [Recording(f"{path}:{d}", TWIN_MOTORWAY, tracks) for d in ("upper", "lower")]
    monkeypatch.setitem(sys.modules, "training.data.highd", highd)

    data = [str(tmp_path / "hand.txt"), "01_tracks.csv"]
    ngsim, names = open_playback(data)
    assert ngsim.reference == "front" and names == [data[0], "01_tracks.csv:upper", "01_tracks.csv:lower"]
    lower, _ = open_playback(data, index=2)
    assert lower.reference == "centre" and lower.name == "01_tracks.csv:lower"
