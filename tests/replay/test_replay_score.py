"""The replay's running score, against values worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.contract import HORIZON_STEPS, INTENTIONS, LEFT, RIGHT
from replay.recording import Playback
from replay.score import LaneChangeTally, RmseTally, Scorer
from training.data.labels import LaneChangeEvent
from training.data.roads import TWIN_MOTORWAY
from training.data.tracks import Recording, Track

LANE_X = 5.625  # m, centre of the motorway's middle lane


def straight_track(vid: int, steps: int = 200, speed: float = 20.0) -> Track:
    k = np.arange(steps)
    return Track(vid, 1, np.full(steps, LANE_X), 100.0 + speed * 0.1 * k, np.full(steps, 2))


def prediction(track_id: str, x: np.ndarray, y: np.ndarray, probabilities=(0.8, 0.1, 0.1)) -> dict:
    """A StreamAnswer prediction whose most probable trajectory is (x, y) (HORIZON_STEPS,) m."""
    return {
        "track_id": track_id,
        "intention": dict(zip(INTENTIONS, probabilities, strict=True)),
        "trajectory": {"x": x.tolist(), "y": y.tolist()},
    }


def test_an_error_counts_only_once_its_truth_has_happened():
    tally = RmseTally()
    dx2 = np.full((2, 1, 5), 4.0)  # 2 m off laterally at every horizon, both methods
    dy2 = np.zeros((2, 1, 5))
    tally.add(100, dx2, dy2, np.ones((1, 5), dtype=bool))
    tally.release(109)
    assert tally.snapshot()["n"] == [0, 0, 0, 0, 0]
    tally.release(110)  # 1 s after the prediction
    snap = tally.snapshot()
    assert snap["n"] == [1, 0, 0, 0, 0]
    assert snap["model"]["rmse_m"] == [2.0, None, None, None, None]
    tally.release(150)
    assert tally.snapshot()["n"] == [1, 1, 1, 1, 1]


def test_rmse_is_over_predictions_at_one_horizon_and_skips_unknown_truth():
    tally = RmseTally()
    # Two predictions: lateral errors 1 m and 3 m, longitudinal 0 and 4 m; the second has no truth at 5 s.
    dx2 = np.broadcast_to(np.array([1.0, 9.0])[None, :, None], (2, 2, 5)).copy()
    dy2 = np.broadcast_to(np.array([0.0, 16.0])[None, :, None], (2, 2, 5)).copy()
    known = np.ones((2, 5), dtype=bool)
    known[1, 4] = False
    tally.add(0, dx2, dy2, known)
    tally.release(50)
    snap = tally.snapshot()
    assert snap["n"] == [2, 2, 2, 2, 1]
    # lateral sqrt((1 + 9) / 2) = 2.236; Euclidean sqrt((1 + 9 + 0 + 16) / 2) = 3.606; at 5 s only the first
    assert snap["model"]["rmse_lat_m"] == [2.236, 2.236, 2.236, 2.236, 1.0]
    assert snap["model"]["rmse_m"][:4] == [3.606] * 4 and snap["model"]["rmse_m"][4] == 1.0


def test_the_scorer_compares_the_answer_and_constant_velocity_with_the_recording():
    playback = Playback(Recording("hand.txt", TWIN_MOTORWAY, [straight_track(7)]), "front")
    frame = 60  # the track's step 59: a full window behind it
    future = np.arange(1, HORIZON_STEPS + 1)
    true_y = 100.0 + 2.0 * (59 + future)
    answer = [prediction("7", np.full(HORIZON_STEPS, LANE_X + 1.0), true_y)]  # 1 m to the right, on time
    assert playback.frame_at(frame - playback.start_frame).tracks.tolist() == [0]
    assert Scorer(playback).add_answer(frame, answer) == []
    scorer = Scorer(playback)
    scorer.add_answer(frame, answer)
    scorer.add_answer(frame + 50, [])  # 5 s later: every horizon has happened
    rmse = scorer.snapshot()["rmse"]
    assert rmse["n"] == [1] * 5
    assert rmse["model"]["rmse_m"] == [1.0] * 5 and rmse["model"]["rmse_lat_m"] == [1.0] * 5
    assert rmse["constant_velocity"]["rmse_m"] == pytest.approx([0.0] * 5, abs=1e-3)  # exact on a straight track


def event(direction: int, crossing_time_s: float, to_lane: int) -> LaneChangeEvent:
    return LaneChangeEvent(
        recording_index=0,
        track_index=0,
        track_key="7",
        vehicle_id=7,
        crossing_index=int(crossing_time_s / 0.1) + 1,
        crossing_time_s=crossing_time_s,
        direction=direction,
        from_lane=1,
        to_lane=to_lane,
    )


def windows(playback: Playback, frame: int) -> tuple[np.ndarray, np.ndarray]:
    return playback.windows(np.array([0]), frame)


def test_a_lane_change_is_recognised_when_its_intention_stays_above_one_half_up_to_the_crossing():
    playback = Playback(Recording("hand.txt", TWIN_MOTORWAY, [straight_track(7)]), "front")
    # The track starts at frame 1, so its crossing at 10.0 s after its first step is at 10.1 s: frame 101.
    tally = LaneChangeTally(playback, [event(LEFT, 10.0, 0)])
    for frame in range(60, 101):  # predictions from 4.1 s before the crossing up to 0.1 s before it
        p_left = 0.9 if frame >= 90 else 0.2  # recognised from frame 90: 1.1 s ahead
        probabilities = np.array([[1 - p_left, p_left, 0.0]])
        tally.observe(frame, np.array([0]), probabilities, *windows(playback, frame))
    assert tally.release(100, playback.keys) == []  # not crossed yet
    (decided,) = tally.release(101, playback.keys)
    assert decided == {"track_id": "7", "direction": "left", "anticipation_s": 1.1, "recognised": True}
    assert tally.snapshot() == {
        "events": 1,
        "recognised": 1,
        "share": 1.0,
        "median_s": 1.1,
        "unseen": 0,
        "pending": 0,
    }


def test_a_change_seen_only_after_its_crossing_is_not_scored():
    playback = Playback(Recording("hand.txt", TWIN_MOTORWAY, [straight_track(7)]), "front")
    tally = LaneChangeTally(playback, [event(RIGHT, 3.0, 2)])  # crossed at frame 31, before any full window
    (decided,) = tally.release(31, playback.keys)
    assert decided["anticipation_s"] is None and not decided["recognised"]
    snap = tally.snapshot()
    assert (snap["events"], snap["unseen"], snap["share"]) == (0, 1, None)
