"""Interactions (training/data/interaction_stats.py, driving_stats items 11-13) on hand-made traffic
whose gaps, headways and speed differences are computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.contract import DT_S
from training.data.driving_stats import StatsConfig, driving_stats
from training.data.interaction_stats import (
    Y_CENTRE,
    Y_FRONT,
    LaneIndex,
    Points,
    beside_keepers,
    build_points,
    following,
    side_gaps,
    y_reference,
)
from training.data.tracks import Recording, Road, Track

LANE_W = 3.5  # m
ROAD = Road("test-4-lanes", tuple(k * LANE_W for k in range(5)))  # lanes 0..3, 0 leftmost
STEPS = 21  # 2 s at 10 Hz


def centre(lane: int) -> float:
    return (lane + 0.5) * LANE_W


def points(recording, frame, lane, front, length=4.0, speed=25.0) -> Points:
    """Points by hand: one recording per distinct value, views spanning all fronts."""
    recording = np.asarray(recording, dtype=np.int64)
    front = np.asarray(front, dtype=np.float64)
    n_rec = int(recording.max()) + 1
    length = np.broadcast_to(np.asarray(length, dtype=np.float64), front.shape)
    return Points(
        recording=recording,
        frame=np.asarray(frame, dtype=np.int64),
        lane=np.asarray(lane, dtype=np.int64),
        front=front,
        rear=front - length,
        speed=np.broadcast_to(np.asarray(speed, dtype=np.float64), front.shape).copy(),
        view_lo=np.array([front[recording == r].min() for r in range(n_rec)]),
        view_hi=np.array([front[recording == r].max() for r in range(n_rec)]),
        longest=np.array([length[recording == r].max() for r in range(n_rec)]),
    )


# ----------------------------------------------------------------------------------------------
# The neighbour search


def test_y_reference_of_each_reader():
    def rec(source: str) -> Recording:
        return Recording(source, ROAD, [])

    assert y_reference(rec("../shared/data/highd/01#upper")) == Y_CENTRE
    assert y_reference(rec("../shared/data/highd/01#lower")) == Y_CENTRE
    assert y_reference(rec("data/twin/sumo-motorway-free.txt")) == Y_FRONT
    assert y_reference(rec("sumo:motorway")) == Y_FRONT
    assert y_reference(rec("odd#name.txt")) == Y_FRONT


#        0     1     2     3     4     5     6     7
REC = [0, 0, 0, 0, 0, 0, 1, 0]
FRAME = [5, 5, 5, 5, 6, 5, 5, 5]
LANE = [0, 0, 0, 1, 0, 2, 0, 0]
FRONT = [10.0, 20.0, 30.0, 15.0, 25.0, 12.0, 18.0, 40.0]


@pytest.mark.parametrize(
    ("query", "lane", "ahead", "behind"),
    [
        (1, 0, 2, 0),  # between two in its own lane; point 4 is another frame, point 6 another recording
        (0, 0, 1, -1),  # nobody behind
        (7, 0, -1, 2),  # nobody ahead
        (3, 0, 1, 0),  # from lane 1 into lane 0: 15 m lies between 10 and 20
        (3, 2, -1, 5),  # into lane 2: only point 5, behind it
        (3, 3, -1, -1),  # an empty lane
        (2, 3, -1, -1),  # beyond every lane in use: not frame 6's lane 0
        (2, -1, -1, -1),
        (5, 1, 3, -1),  # into lane 1: point 3 ahead
        (3, 1, -1, -1),  # its own lane holds only itself
        (6, 0, -1, -1),  # alone in its recording
        (4, 1, -1, -1),  # frame 6 has only lane 0
    ],
)
def test_around_finds_the_nearest_ahead_and_behind(query, lane, ahead, behind):
    index = LaneIndex(points(REC, FRAME, LANE, FRONT))
    a, b = index.around(np.array([query]), np.array([lane]))
    assert (int(a[0]), int(b[0])) == (ahead, behind)


def test_around_matches_a_brute_force_search():
    rng = np.random.default_rng(1)
    n = 600
    p = points(rng.integers(0, 2, n), rng.integers(0, 15, n), rng.integers(0, 3, n), rng.uniform(-50.0, 400.0, n))
    index = LaneIndex(p)
    i = np.repeat(np.arange(n), 3)
    lane = np.tile(np.arange(3), n)
    ahead, behind = index.around(i, lane)
    for k in range(i.size):
        q, ln = i[k], lane[k]
        same = (p.recording == p.recording[q]) & (p.frame == p.frame[q]) & (p.lane == ln)
        same[q] = False
        fwd = np.flatnonzero(same & (p.front > p.front[q]))
        back = np.flatnonzero(same & (p.front <= p.front[q]))
        assert ahead[k] == (fwd[np.argmin(p.front[fwd])] if fwd.size else -1)
        assert behind[k] == (back[np.argmax(p.front[back])] if back.size else -1)


def test_side_gaps_are_bumper_to_bumper_within_range_and_in_view():
    # One lane of one frame: fronts 0 (the view's start), 100, 120, 300, 500 (its end); length 5 m.
    p = points([0] * 5, [1] * 5, [0] * 5, [0.0, 100.0, 120.0, 300.0, 500.0], length=5.0)
    index = LaneIndex(p)
    lead, lag = side_gaps(index, np.array([1, 2, 3]), np.array([0, 0, 0]), range_m=100.0)
    # 100: lead 115 - 100 = 15; lag: needs a view down to 95 - 100 < 0: not in view.
    # 120: lead: 295 - 120 = 175 > 100: none; lag 115 - 100 = 15.
    # 300: ahead in view up to 300 + 100 + 5 = 405 <= 500: lead 495 - 300 = 195 > 100: none;
    #      lag 295 - 120 = 175: none.
    np.testing.assert_array_equal(lead, [15.0, np.inf, np.inf])
    np.testing.assert_array_equal(lag, [np.nan, 15.0, np.inf])
    lead, _ = side_gaps(index, np.array([3]), np.array([0]), range_m=200.0)
    assert np.isnan(lead[0])  # 300 + 200 + 5 > 500: out of view


def test_overlapping_vehicles_have_a_negative_gap():
    # Lane 0: a car at front 100 (rear 95); lane 1: a car at front 98, side by side.
    p = points([0] * 4, [1] * 4, [0, 1, 2, 2], [100.0, 98.0, 0.0, 400.0], length=5.0)
    lead, lag = side_gaps(LaneIndex(p), np.array([1]), np.array([0]), range_m=50.0)
    assert lead[0] == pytest.approx(95.0 - 98.0)  # rear of the car ahead - own front
    assert np.isinf(lag[0])


def test_beside_keepers_samples_once_a_second_into_the_lanes_that_exist():
    # Frames 10..29 of three vehicles in lanes 0, 1 and 3 of a 4-lane road; the one in lane 3
    # does not keep its lane.
    frames = np.tile(np.arange(10, 30), 3)
    lane = np.repeat([0, 1, 3], 20)
    p = points(np.zeros(60), frames, lane, np.arange(60.0))
    keeping = lane != 3
    i, target = beside_keepers(p, keeping, np.full(60, 4), every_steps=10)
    got = sorted(zip(p.frame[i].tolist(), p.lane[i].tolist(), target.tolist(), strict=True))
    # Frames 10 and 20; lane 0 has only a right neighbour, lane 1 both.
    assert got == [(10, 0, 1), (10, 1, 0), (10, 1, 2), (20, 0, 1), (20, 1, 0), (20, 1, 2)]


# ----------------------------------------------------------------------------------------------
# Following and lane changes through driving_stats


def straight(vehicle_id: int, lane: int, y0: float, speed: float, length: float, steps: int = STEPS) -> Track:
    t = np.arange(steps) * DT_S
    x = np.full(steps, centre(lane))
    return Track(vehicle_id, 100, x, y0 + speed * t, np.zeros(steps, dtype=np.int64), length_m=length)


def markers(steps: int = STEPS) -> list[Track]:
    """Two vehicles 1 km ahead and behind in lane 3: they open the view without being anyone's neighbour."""
    return [straight(90, 3, 1000.0, 25.0, 4.5, steps), straight(91, 3, -1000.0, 25.0, 4.5, steps)]


@pytest.mark.parametrize("source", ["hand-made.txt", "hand-made/01#lower"])
def test_following_gap_headway_and_speed_difference(source):
    # Follower A (4.5 m, 25 m/s) with its front at 100 m; leader B (5 m, 27 m/s) front at 130 m.
    # Gap = 130 + 27 t - 5 - (100 + 25 t) = 25 + 2 t, t = 0 .. 2 s in 21 steps: p10 / p50 / p90
    # 25.4 / 27 / 28.6 m. Time gap = gap / 25; time headway (front to front) = (30 + 2 t) / 25;
    # speed difference 2 m/s. highD's reader puts y at the centre, the NGSIM reader at the front:
    # the same traffic must give the same numbers through either.
    shift = 0.5 if source.endswith("#lower") else 0.0  # y = front - shift * length
    a = straight(1, 1, 100.0 - shift * 4.5, 25.0, 4.5)
    b = straight(2, 1, 130.0 - shift * 5.0, 27.0, 5.0)
    slow = straight(3, 2, 110.0, 4.0, 4.5)  # below 5 m/s: not following, and in another lane
    recording = Recording(source, ROAD, [a, b, slow, *markers()])
    f = driving_stats([recording], StatsConfig(interaction_range_m=50.0)).summary["following"]
    assert f["with_leader"] == STEPS
    # Moving with the range ahead in view: A, B and the marker behind (the one ahead is the view's end).
    assert f["moving_steps"] == 3 * STEPS
    assert f["share_with_leader"] == pytest.approx(1 / 3)
    assert [f["gap"][k] for k in ("p10_m", "p50_m", "p90_m")] == pytest.approx([25.4, 27.0, 28.6])
    assert [f["time_gap"][k] for k in ("p10_s", "p50_s", "p90_s")] == pytest.approx([1.016, 1.08, 1.144])
    assert [f["headway"][k] for k in ("p10_s", "p50_s", "p90_s")] == pytest.approx([1.216, 1.28, 1.344])
    assert [f["speed_diff"][k] for k in ("p10_mps", "p50_mps", "p90_mps")] == pytest.approx([2.0, 2.0, 2.0])


def test_leader_beyond_range_is_no_leader():
    a = straight(1, 1, 100.0, 25.0, 4.5)
    b = straight(2, 1, 130.0, 25.0, 5.0)  # gap 25 m
    recording = Recording("hand-made.txt", ROAD, [a, b, *markers()])
    f = driving_stats([recording], StatsConfig(interaction_range_m=20.0)).summary["following"]
    assert f["with_leader"] == 0 and f["gap"]["p50_m"] is None


def min_jerk(t: np.ndarray, start_s: float, duration_s: float, amplitude_m: float) -> np.ndarray:
    s = np.clip((t - start_s) / duration_s, 0.0, 1.0)
    return amplitude_m * (10 * s**3 - 15 * s**4 + 6 * s**5)


def test_lane_change_lead_and_lag_gaps_in_the_target_lane():
    # C (4 m) changes from lane 2 into lane 1 between A (4.5 m, front 100 + 25 t) and B (5 m,
    # front 140 + 25 t), all at 25 m/s: at any crossing time the lead gap is 140 - 5 - 120 = 15 m
    # and the lag gap 120 - 4 - 100 = 16 m. Lane 3 of D has a vehicle 30 m ahead of C (not in the
    # target lane, so not its lead).
    steps = 150
    t = np.arange(steps) * DT_S
    a = straight(1, 1, 100.0, 25.0, 4.5, steps)
    b = straight(2, 1, 140.0, 25.0, 5.0, steps)
    d = straight(4, 3, 150.0, 25.0, 4.5, steps)
    x = centre(2) + min_jerk(t, 5.0, 5.0, -LANE_W)
    c = Track(3, 100, x, 120.0 + 25.0 * t, np.zeros(steps, dtype=np.int64), length_m=4.0)
    recording = Recording("hand-made.txt", ROAD, [a, b, c, d, *markers(steps)])
    s = driving_stats([recording]).summary
    assert s["lane_changes"]["total"] == 1
    g = s["lane_change_gaps"]
    assert g["changes"] == 1 and g["lead_in_view"] == 1 and g["lag_in_view"] == 1
    assert g["share_no_lead"] == 0.0 and g["share_no_lag"] == 0.0
    assert g["lead"]["p50_m"] == pytest.approx(15.0)
    assert g["lag"]["p50_m"] == pytest.approx(16.0)

    # Without A: no lag vehicle within 100 m.
    s = driving_stats([Recording("hand-made.txt", ROAD, [b, c, d, *markers(steps)])]).summary
    g = s["lane_change_gaps"]
    assert g["share_no_lag"] == 1.0 and g["lag"]["p50_m"] is None
    assert g["lead"]["p50_m"] == pytest.approx(15.0)


def test_gaps_beside_keepers():
    # A keeps lane 1 (front 100 + 25 t, 4.5 m), B keeps lane 2 (front 130 + 25 t, 5 m): 2 s, frames
    # 100..120, sampled at frames 100, 110, 120. A looks into lane 2: lead 125 - 100 = 25 m, no lag;
    # and into lane 0: nothing. B looks into lane 1: lag 125 - 100 = 25 m, no lead; and into lane
    # 3: the markers are 1 km away, and their own samples see nothing within range either.
    a = straight(1, 1, 100.0, 25.0, 4.5)
    b = straight(2, 2, 130.0, 25.0, 5.0)
    s = driving_stats([Recording("hand-made.txt", ROAD, [a, b, *markers()])]).summary
    g = s["keep_gaps"]
    # 3 frames x (A: 2 lanes, B: 2 lanes, each marker in lane 3: lane 2 only)
    assert g["samples"] == 3 * 6
    # In view ahead: all but the marker ahead; behind: all but the marker behind.
    assert g["lead_in_view"] == 3 * 5 and g["lag_in_view"] == 3 * 5
    assert g["share_no_lead"] == pytest.approx(4 / 5)  # only A into lane 2 has a lead
    assert g["share_no_lag"] == pytest.approx(4 / 5)  # only B into lane 1 has a lag
    assert g["lead"]["p10_m"] == pytest.approx(25.0) and g["lead"]["p90_m"] == pytest.approx(25.0)
    assert g["lag"]["p50_m"] == pytest.approx(25.0)


def test_build_points_puts_highd_boxes_and_ngsim_fronts_on_the_same_bumpers():
    tr = straight(1, 0, 50.0, 20.0, 6.0, steps=3)
    front_ref = build_points([Recording("f.txt", ROAD, [tr])], [(0, 0)], np.zeros(3), np.full(3, 20.0))
    centre_ref = build_points([Recording("01#upper", ROAD, [tr])], [(0, 0)], np.zeros(3), np.full(3, 20.0))
    np.testing.assert_allclose(front_ref.front, [50.0, 52.0, 54.0])
    np.testing.assert_allclose(front_ref.rear, [44.0, 46.0, 48.0])
    np.testing.assert_allclose(centre_ref.front, [53.0, 55.0, 57.0])
    np.testing.assert_allclose(centre_ref.rear, [47.0, 49.0, 51.0])
    np.testing.assert_array_equal(front_ref.frame, [100, 101, 102])
    assert front_ref.longest.tolist() == [6.0] and front_ref.view_hi.tolist() == [54.0]
    # A reader's own declaration wins over the name of the recording.
    declared = build_points([Recording("f.txt", ROAD, [tr])], [(0, 0)], np.zeros(3), np.full(3, 20.0), [Y_CENTRE])
    np.testing.assert_allclose(declared.front, centre_ref.front)
    with pytest.raises(ValueError, match="references"):
        build_points([Recording("f.txt", ROAD, [tr])], [(0, 0)], np.zeros(3), np.full(3, 20.0), ["rear"])


def test_following_skips_steps_whose_range_ahead_is_out_of_view():
    # Three cars in one lane, fronts 100, 120 and 140 m + 25 t (bumper gaps 15.5 m), and nothing
    # else: the view ends at the highest front, 140 + 25 * 2 = 190 m. With a 30 m range a step is
    # looked at if its front + 30 + 4.5 <= 190: the car at 100 at every t (21 steps), the one at 120
    # for t <= 1.42 s (15 steps), the one at 140 for t <= 0.62 s (7 steps, without a leader).
    cars = [straight(k, 1, 100.0 + 20.0 * k, 25.0, 4.5) for k in range(3)]
    p = build_points(
        [Recording("f.txt", ROAD, cars)],
        [(0, 0), (0, 1), (0, 2)],
        np.ones(3 * STEPS),
        np.full(3 * STEPS, 25.0),
    )
    f = following(LaneIndex(p), range_m=30.0, min_speed_mps=5.0)
    assert f.moving_in_view == STEPS + 15 + 7
    assert f.follower.size == STEPS + 15
    np.testing.assert_allclose(f.gap_m, 15.5)
    np.testing.assert_allclose(f.headway_s, 20.0 / 25.0)
    slow = following(LaneIndex(p), range_m=30.0, min_speed_mps=25.0)  # v_y must exceed the threshold
    assert slow.moving_in_view == 0
