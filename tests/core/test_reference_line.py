"""The reference line's road frame by hand: known values, continuity at vertices, its ends, and
every line it refuses, named."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core import reference_line as rl
from app.core.box_grid import BoxGrid
from app.core.reference_line import AMBIGUOUS, INSIDE, OUTSIDE, ReferenceLine, ReferenceLineError, band_of

MARKINGS = np.array([-5.5, -1.83, 1.83, 5.5])  # three lanes around the line, on the middle lane's centre
BAND = band_of(MARKINGS)  # (-13.0, 13.0)


def corner(turn_deg: float, leg_m: float = 100.0) -> np.ndarray:
    """Two legs of leg_m along +x, then turned left by turn_deg at the origin."""
    a = math.radians(turn_deg)
    return np.array([[-leg_m, 0.0], [0.0, 0.0], [leg_m * math.cos(a), leg_m * math.sin(a)]])


def test_the_band_reaches_the_margin_beyond_the_outer_markings_and_always_the_line():
    assert band_of(MARKINGS) == (-13.0, 13.0)
    assert band_of(np.array([0.0, 3.66, 7.32])) == (-7.5, 7.32 + 7.5)
    assert band_of(np.array([20.0, 23.0])) == (0.0, 30.5)  # the line itself stays in its own frame


def test_a_straight_line_is_the_road_aligned_frame_turned():
    # Along +y in the world: the direction of travel is north, so "right" is east (+x).
    line = ReferenceLine([[10.0, 0.0], [10.0, 500.0]], *BAND)
    points = line.to_road(np.array([12.0, 7.5, 10.0]), np.array([100.0, 250.0, 0.0]))
    np.testing.assert_allclose(points.s, [100.0, 250.0, 0.0])
    np.testing.assert_allclose(points.d, [2.0, -2.5, 0.0])
    assert points.status.tolist() == [INSIDE] * 3
    x, y = line.to_world(points.s, points.d)
    np.testing.assert_allclose(x, [12.0, 7.5, 10.0])
    np.testing.assert_allclose(y, [100.0, 250.0, 0.0])


@pytest.mark.parametrize("turn_deg", [-60.0, -10.0, 10.0, 60.0, 90.0])
def test_the_frame_is_continuous_across_a_vertex_without_gap_or_overlap(turn_deg):
    """Walking along an offset line across a vertex: every point has exactly one road position,
    s moves on without a jump, and d stays the same (the miter line is shared)."""
    line = ReferenceLine(corner(turn_deg), *BAND)
    for d in (-12.0, -4.0, 0.0, 4.0, 12.0):
        s = np.linspace(60.0, 140.0, 4001)  # 2 cm steps across the vertex at s = 100 m
        x, y = line.to_world(s, np.full_like(s, d))
        back = line.to_road(x, y)
        assert np.all(back.status == INSIDE), (turn_deg, d)
        np.testing.assert_allclose(back.s, s, atol=1e-9)
        np.testing.assert_allclose(back.d, d, atol=1e-9)
        step = np.hypot(np.diff(x), np.diff(y))
        assert step.max() < 0.02 * 2.5  # the world points move on smoothly too: no jump at the vertex


def test_outside_a_bend_nearest_segment_would_stall_but_the_miter_frame_moves_on():
    """A point sweeping around the outside of a 60 degree corner, at a constant 10 m from the
    vertex: nearest-segment projection gives it s = 100 m throughout (the wedge of the vertex);
    here s grows with the angle, and d is its distance to each segment's line."""
    line = ReferenceLine(corner(60.0), *BAND)
    angles = np.radians(np.linspace(-90.0 + 1.0, -30.0 - 1.0, 7))  # right of both legs, inside the wedge
    x, y = 10.0 * np.cos(angles), 10.0 * np.sin(angles)
    points = line.to_road(x, y)
    assert np.all(points.status == INSIDE)
    assert np.all(np.diff(points.s) > 0.05)
    assert points.s[0] < 100.0 < points.s[-1]


def test_arc_length_and_offset_on_a_circle_at_the_vertices_are_exact():
    radius, step = 500.0, math.radians(0.5)
    phi = step * np.arange(121)
    line = ReferenceLine(np.c_[radius * np.sin(phi), radius - radius * np.cos(phi)], *BAND)  # left turn
    chord = 2 * radius * math.sin(step / 2)
    # A point r from the centre on vertex k's ray: the miter is radial with length 1 / cos(step/2).
    k, r = np.array([3, 40, 119]), np.array([505.0, 496.0, 510.0])
    points = line.to_road(r * np.sin(phi[k]), radius - r * np.cos(phi[k]))
    np.testing.assert_allclose(points.s, k * chord, atol=1e-9)
    np.testing.assert_allclose(points.d, (r - radius) * math.cos(step / 2), atol=1e-9)  # outward is right


def test_beyond_its_ends_the_line_goes_on_straight_for_predictions_but_holds_no_history():
    line = ReferenceLine([[0.0, 0.0], [100.0, 0.0], [200.0, 20.0]], *BAND)
    x, y = line.to_world(np.array([-10.0, line.length + 30.0]), np.array([2.0, -3.0]))
    tx, ty = np.array([100.0, 20.0]) / math.hypot(100.0, 20.0)  # the last segment's direction
    np.testing.assert_allclose([x[0], y[0]], [-10.0, -2.0])  # right of +x is -y
    np.testing.assert_allclose([x[1], y[1]], [200.0 + 30.0 * tx - 3.0 * ty, 20.0 + 30.0 * ty + 3.0 * tx])
    assert line.to_road(x, y).status.tolist() == [OUTSIDE, OUTSIDE]
    assert line.describe(x[0], y[0]) == ("before", "lies 10.0 m before the reference line's first point")
    reason, words = line.describe(x[1], y[1])
    assert reason == "after" and words.startswith("lies 30.0 m past the reference line's last point")


def test_a_point_beyond_the_band_is_outside_and_described_with_its_distance():
    line = ReferenceLine([[0.0, 0.0], [100.0, 0.0]], *BAND)
    points = line.to_road(np.array([50.0, 50.0, 50.0]), np.array([-12.9, -13.1, 40.0]))
    assert points.status.tolist() == [INSIDE, OUTSIDE, OUTSIDE]
    assert np.isnan(points.s[1:]).all() and np.isnan(points.d[1:]).all()
    reason, words = line.describe(50.0, 40.0)
    assert reason == "far" and words.startswith("is 40.0 m to the left of the reference line, outside the band")


def test_any_shape_in_any_shape_out():
    line = ReferenceLine([[0.0, 0.0], [100.0, 0.0]], *BAND)
    x, y = np.full((3, 4, 5), 50.0), np.full((3, 4, 5), -1.0)
    points = line.to_road(x, y)
    assert points.s.shape == points.d.shape == points.status.shape == (3, 4, 5)
    assert line.to_world(points.s, points.d)[0].shape == (3, 4, 5)


def test_a_line_that_overlaps_itself_marks_points_there_ambiguous_when_not_checked():
    """The constructor refuses such lines; the per-point check is the safety net between its
    samples, tested here on a line whose overlap check is skipped."""

    class Unchecked(ReferenceLine):
        def _check_no_overlap(self) -> None:
            pass

    line = Unchecked(LOOP, *BAND)
    points = line.to_road(np.array([150.0, 150.0]), np.array([5.0, -5.0]))
    assert points.status.tolist() == [AMBIGUOUS, INSIDE]
    assert line.describe(150.0, 5.0)[0] == "overlap"


# Along y = 0, round a loop of 100 m bends, and on along y = 10 m: its band (13 m either side)
# overlaps itself between the first and the last leg.
LOOP = [[0.0, 0.0], [200.0, 0.0], [200.0, 100.0], [100.0, 100.0], [100.0, 10.0], [300.0, 10.0]]


@pytest.mark.parametrize(
    ("case", "points", "field", "words"),
    [
        ("one point", [[0.0, 0.0]], "reference_line", "at least 2 points"),
        ("not pairs", [[0.0, 0.0, 1.0], [1.0, 2.0, 3.0]], "reference_line", "list of [x, y] points"),
        ("ragged", [[0.0, 0.0], [1.0]], "reference_line", "list of [x, y] points"),
        ("too many points", [[float(k), 0.0] for k in range(rl.MAX_POINTS + 1)], "reference_line", "at most 5000"),
        ("NaN", [[0.0, 0.0], [10.0, float("nan")]], "reference_line[1]", "not finite"),
        ("infinite", [[0.0, 0.0], [math.inf, 0.0]], "reference_line[1]", "not finite"),
        ("repeated point", [[0.0, 0.0], [10.0, 0.0], [10.0, 0.0], [20.0, 0.0]], "reference_line[2]", "repeats"),
        ("nearly repeated", [[0.0, 0.0], [10.0, 0.0], [10.005, 0.0], [20.0, 0.0]], "reference_line[2]", "repeats"),
        ("reverses", [[0.0, 0.0], [100.0, 0.0], [50.0, 1.0]], "reference_line[1]", "folds back"),
        ("turns 120 degrees", corner(120.0).tolist(), "reference_line[1]", "turns by 120 degrees"),
        ("bends too sharply", corner(60.0, leg_m=10.0).tolist(), "reference_line[1]", "bends too sharply"),
        ("loops back near itself", LOOP, "reference_line", "comes back near itself"),
        ("crosses itself", [[0.0, 0.0], [200.0, 0.0], [200.0, 200.0], [100.0, 200.0], [100.0, -100.0]], None, None),
        ("too long", [[0.0, 0.0], [rl.MAX_LENGTH_M + 1.0, 0.0]], "reference_line", "at most 100 km"),
        # 5 cm apart: 521 points within the band's 26 m, where 200 give a point every 13 cm
        ("too dense", [[0.05 * k, 0.0] for k in range(1000)], "reference_line[0]", "too dense: 521 points"),
    ],
)
def test_lines_that_are_no_road_frame_are_refused_naming_the_point(case, points, field, words):
    with pytest.raises(ReferenceLineError) as caught:
        ReferenceLine(points, *BAND)
    if field is not None:
        assert caught.value.field == field, (case, str(caught.value))
        assert words in str(caught.value), (case, str(caught.value))


def test_a_crossing_is_refused_as_coming_back_near_itself():
    with pytest.raises(ReferenceLineError, match="comes back near itself"):
        ReferenceLine([[0.0, 0.0], [200.0, 0.0], [200.0, 200.0], [100.0, 200.0], [100.0, -100.0]], *BAND)


def test_a_hairpin_wide_enough_for_both_bands_is_accepted():
    """Out and back 60 m apart with a band of 13 m either side: the bands do not meet (26 m), and
    the two right angles on 60 m bend no tighter than 26 m (twice the inner reach)."""
    line = ReferenceLine([[0.0, 0.0], [300.0, 0.0], [300.0, 60.0], [0.0, 60.0]], *BAND)
    points = line.to_road(np.array([150.0, 150.0]), np.array([-5.0, 65.0]))
    np.testing.assert_allclose(points.d, [5.0, 5.0])  # both outside the bends, to the right
    # 5 m outside a right-angled bend the offset segment reaches 5 m further, to the miter line:
    # its 305 m stand for the segment's 300 m, so s runs 300 / 305 as fast along it.
    np.testing.assert_allclose(points.s, [150.0 * 300 / 305, 360.0 + 155.0 * 300 / 305])


def test_the_sharpest_bend_allowed_is_twice_the_reach_on_its_inner_side():
    reach = -BAND[0]  # 13 m to the left, the inner side of a left bend
    for radius, accepted in ((2.05 * reach, True), (1.9 * reach, False)):
        phi = np.radians(np.arange(0.0, 91.0, 1.0))
        points = np.c_[radius * np.sin(phi), radius - radius * np.cos(phi)]
        if accepted:
            ReferenceLine(points, *BAND)
        else:
            with pytest.raises(ReferenceLineError, match="bends too sharply"):
                ReferenceLine(points, *BAND)


def test_the_band_must_contain_the_line():
    with pytest.raises(ValueError, match="band must contain the line"):
        ReferenceLine([[0.0, 0.0], [1.0, 0.0]], 1.0, 5.0)


def test_the_grid_finds_every_box_holding_a_point_and_nothing_far():
    lo = np.array([[0.0, 0.0], [50.0, 50.0], [-30.0, 5.0]])
    hi = np.array([[10.0, 10.0], [200.0, 60.0], [-20.0, 15.0]])
    grid = BoxGrid(lo, hi, np.array([0, 1, 1]), n_items=2, cell_m=7.0)
    items, held = grid.candidates(np.array([5.0, 150.0, -25.0, 1e6, -1e300]), np.array([5.0, 55.0, 10.0, 0.0, 0.0]))
    found = [sorted(set(items[p][held[p]].tolist())) for p in range(5)]
    assert found[0] == [0] and found[1] == [1] and found[2] == [1]
    assert found[3] == [] and found[4] == []
