"""The surrounding vehicles of a scene: the six neighbour slots, their gaps, speeds and flags."""

from __future__ import annotations

import numpy as np
import pytest

from app.core import road
from app.core.contract import DT_S, NEIGHBOUR_RANGE_M, NEIGHBOUR_SLOTS, SURROUNDING_FEATURES
from app.core.surroundings import (
    N_SURROUNDING,
    SPEED_FIT_STEPS,
    causal_speed,
    empty_surroundings,
    point_surroundings,
    scene_surroundings,
)

MARKINGS = np.array([0.0, 3.5, 7.0, 10.5])  # three lanes, centres 1.75, 5.25, 8.75
COL = {name: i for i, name in enumerate(SURROUNDING_FEATURES)}
T = 50


def _constant_speed(y0: float, v: float, lateral: float, steps: int = T) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(steps) * DT_S
    return np.full(steps, lateral), y0 + v * t


def test_each_slot_holds_the_nearest_vehicle_of_its_lane_and_side():
    rows = [
        _constant_speed(0.0, 20.0, 5.25),  # the target, middle lane
        _constant_speed(30.0, 22.0, 5.25),  # leads it in its lane
        _constant_speed(60.0, 25.0, 5.25),  # further ahead: not the leader
        _constant_speed(-20.0, 19.0, 5.25),  # follows it
        _constant_speed(5.0, 20.0, 1.75),  # ahead in the lane to the left
        _constant_speed(-150.0, 20.0, 8.75),  # behind on the right, beyond range
    ]
    x = np.array([r[0] for r in rows])
    y = np.array([r[1] for r in rows])
    last = scene_surroundings(x, y, MARKINGS)[0, -1]
    assert last[COL["lead_gap"]] == pytest.approx(30.0 + 2.0 * 4.9)
    assert last[COL["lead_dv"]] == pytest.approx(2.0, abs=1e-6)
    assert last[COL["lead_seen"]] == 1.0
    assert last[COL["follow_gap"]] == pytest.approx(20.0 + 1.0 * 4.9)
    assert last[COL["follow_dv"]] == pytest.approx(-1.0, abs=1e-6)
    assert last[COL["left_lead_gap"]] == pytest.approx(5.0)
    assert last[COL["left_lead_seen"]] == 1.0 and last[COL["left_follow_seen"]] == 0.0
    assert last[COL["left_follow_gap"]] == NEIGHBOUR_RANGE_M  # an empty slot
    assert last[COL["right_lead_seen"]] == 0.0 and last[COL["right_follow_seen"]] == 0.0
    assert last[COL["left_lane_exists"]] == 1.0 and last[COL["right_lane_exists"]] == 1.0
    # The vehicle in the leftmost lane has no lane to its left, and the target beside it behind.
    left_vehicle = scene_surroundings(x, y, MARKINGS)[4, -1]
    assert left_vehicle[COL["left_lane_exists"]] == 0.0 and left_vehicle[COL["left_lead_seen"]] == 0.0
    assert left_vehicle[COL["right_follow_seen"]] == 1.0  # the target, 5 m behind in the lane beside
    assert left_vehicle[COL["right_follow_gap"]] == pytest.approx(5.0)


def test_a_vehicle_seen_for_a_few_steps_is_a_neighbour_only_where_seen():
    x_target, y_target = _constant_speed(0.0, 20.0, 5.25)
    x_late, y_late = _constant_speed(10.0, 20.0, 5.25)
    x_late[:45], y_late[:45] = np.nan, np.nan  # first seen 0.5 s before the present
    s = scene_surroundings(np.stack([x_target, x_late]), np.stack([y_target, y_late]), MARKINGS)
    assert np.all(s[0, :45, COL["lead_seen"]] == 0.0)
    assert np.all(s[0, 45:, COL["lead_seen"]] == 1.0)
    # At its first sighting its speed is unknown: dv 0; from its second on, it is fitted.
    assert s[0, 45, COL["lead_dv"]] == 0.0
    assert s[0, 49, COL["lead_dv"]] == pytest.approx(0.0, abs=1e-9)
    assert np.array_equal(s[1, :45], empty_surroundings((45,)))  # unseen steps of a track: empty


def _brute_force(x: np.ndarray, y: np.ndarray, speed: np.ndarray, i: int, t: int) -> np.ndarray:
    """The slots of track i at step t by looking at every other vehicle (the definition)."""
    out = empty_surroundings(())
    lanes = road.current_lane(x[:, t], MARKINGS)
    n_lanes = MARKINGS.size - 1
    out[COL["left_lane_exists"]] = lanes[i] > 0
    out[COL["right_lane_exists"]] = lanes[i] < n_lanes - 1
    for slot, offset, lead in (
        ("left_lead", -1, True),
        ("left_follow", -1, False),
        ("lead", 0, True),
        ("follow", 0, False),
        ("right_lead", 1, True),
        ("right_follow", 1, False),
    ):
        best = None
        for j in range(x.shape[0]):
            if j == i or lanes[j] != lanes[i] + offset:
                continue
            d = y[j, t] - y[i, t]
            ahead = d > 0 if offset == 0 else d >= 0
            if (lead and ahead) or (not lead and d < 0):
                if best is None or abs(d) < abs(y[best, t] - y[i, t]):
                    best = j
        if best is not None and abs(y[best, t] - y[i, t]) <= NEIGHBOUR_RANGE_M:
            dv = speed[best, t] - speed[i, t]
            out[COL[f"{slot}_gap"]] = abs(y[best, t] - y[i, t])
            out[COL[f"{slot}_dv"]] = dv if np.isfinite(dv) else 0.0
            out[COL[f"{slot}_seen"]] = 1.0
    return out


@pytest.mark.parametrize("seed", range(3))
def test_the_sorted_search_agrees_with_looking_at_every_pair(seed):
    rng = np.random.default_rng(seed)
    n, steps = 40, 12
    x = rng.uniform(0.2, 10.3, (n, 1)) + rng.normal(0.0, 0.3, (n, steps))
    x = np.clip(x, 0.0, 10.5)
    y = rng.uniform(0.0, 300.0, (n, 1)) + rng.uniform(15.0, 30.0, (n, 1)) * np.arange(steps) * DT_S
    run_length = np.broadcast_to(np.arange(1, steps + 1), (n, steps))
    speed = causal_speed(y.ravel(), run_length.ravel()).reshape(n, steps)
    s = scene_surroundings(x, y, MARKINGS)
    assert s.shape == (n, steps, N_SURROUNDING) and s.dtype == np.float32
    for i in range(n):
        for t in (0, 5, steps - 1):
            np.testing.assert_allclose(s[i, t], _brute_force(x, y, speed, i, t), atol=1e-4)


def test_causal_speed_is_the_slope_of_the_last_second_and_unknown_at_a_first_sighting():
    y = 3.0 + 12.5 * np.arange(30) * DT_S  # 12.5 m/s
    speed = causal_speed(y, np.arange(1, 31))
    assert np.isnan(speed[0])
    np.testing.assert_allclose(speed[1:], 12.5, atol=1e-9)
    # Two vehicles laid end to end: the second's first sample has no speed, whatever precedes it.
    both = np.concatenate([y, 100.0 + 30.0 * np.arange(15) * DT_S])
    run = np.concatenate([np.arange(1, 31), np.arange(1, 16)])
    speed = causal_speed(both, run)
    assert np.isnan(speed[30]) and speed[31] == pytest.approx(30.0)
    # Only the samples up to each step count: a later jump does not change an earlier speed.
    jumped = y.copy()
    jumped[20:] += 50.0
    np.testing.assert_allclose(causal_speed(jumped, np.arange(1, 31))[1:20], 12.5, atol=1e-9)
    assert SPEED_FIT_STEPS == 10


def test_points_of_other_instants_never_meet():
    # Two vehicles at the same place and lane, but at instants 0 and 1: neither sees the other.
    out = point_surroundings(
        np.array([0, 1]), np.array([1, 1]), np.array([10.0, 20.0]), np.array([20.0, 20.0]), np.int64(3)
    )
    seen = [COL[f"{slot}_seen"] for slot in NEIGHBOUR_SLOTS]
    assert not out[:, seen].any()


def test_the_windows_of_a_recording_see_what_the_service_sees_in_the_same_scene():
    from training.data.tracks import Recording, Road, Track
    from training.data.windows import WindowConfig, build_windows

    rng = np.random.default_rng(4)
    tracks = []
    for k in range(12):
        first = int(rng.integers(0, 40))
        steps = 160 - first
        lane_centre = 1.75 + 3.5 * (k % 3)
        x = lane_centre + rng.normal(0.0, 0.05, steps)
        y = rng.uniform(0, 200) + rng.uniform(18, 28) * np.arange(steps) * DT_S
        tracks.append(Track(vehicle_id=k + 1, first_frame=first, x=x, y=y, lane_id=np.zeros(steps, dtype=int)))
    recording = Recording("synthetic", Road("three-lane", tuple(MARKINGS)), tracks)
    windows = build_windows([recording], WindowConfig(stride_steps=10, history_steps=T, horizon_steps=20))
    assert len(windows) > 0
    checked = 0
    for w in range(len(windows)):
        end = int(windows.end_frame[w])
        # The scene at that instant, as a client would send it: every vehicle seen then, each with
        # the last T steps it was seen in (NaN before it was first seen).
        xs, ys, target = [], [], None
        for track in tracks:
            last = end - track.first_frame
            if last < 0 or last >= len(track):
                continue
            grid_x, grid_y = np.full(T, np.nan), np.full(T, np.nan)
            first = max(0, last - T + 1)
            grid_x[T - (last - first + 1) :] = track.x[first : last + 1]
            grid_y[T - (last - first + 1) :] = track.y[first : last + 1]
            if track.key == windows.vehicle_key[w]:
                target = len(xs)
            xs.append(grid_x)
            ys.append(grid_y)
        served = scene_surroundings(np.array(xs), np.array(ys), MARKINGS)[target]
        offline = windows.surroundings[w]
        # Gaps, flags and lanes are the same at every step. Speeds are fitted over the samples each
        # side has: the same once every vehicle in a slot has a second of history in the grid.
        no_dv = [i for i, name in enumerate(SURROUNDING_FEATURES) if not name.endswith("_dv")]
        np.testing.assert_allclose(served[:, no_dv], offline[:, no_dv], atol=1e-4)
        np.testing.assert_allclose(served[SPEED_FIT_STEPS:], offline[SPEED_FIT_STEPS:], atol=1e-3)
        checked += 1
    assert checked == len(windows)
