"""Property-based tests of the reference line's road frame: the round trip world -> road -> world
(and back), arc length and offset on circles of known radius, and invariance to a rotation and a
translation of the whole scene."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from app.core import reference_line as rl
from app.core.reference_line import INSIDE, ReferenceLine, ReferenceLineError, band_of

ROUND_TRIP_M = 1e-7  # float64 on coordinates up to 1e5 m: a few 1e-11 m; this leaves room


@st.composite
def markings(draw) -> np.ndarray:
    """1..5 lanes of 2.5..4.5 m, the line anywhere from their left edge to their right edge."""
    lanes = draw(st.integers(1, 5))
    width = draw(st.floats(2.5, 4.5))
    left = -draw(st.floats(0.0, 1.0)) * lanes * width
    return left + width * np.arange(lanes + 1)


@st.composite
def roads(draw) -> tuple[ReferenceLine, np.ndarray]:
    """(line, markings): a line a road could have, and the checks must accept.

    Segments 0.5..40 m; at each vertex a turn small enough for the band (its offset segments
    keep at least 60 % of their length, the checks ask for 50 %), at most 150 degrees in all so
    that the line cannot come back near itself; anywhere in a 100 km square, heading anywhere."""
    m = draw(markings())
    d_min, d_max = band_of(m)
    reach = max(-d_min, d_max)
    n = draw(st.integers(2, 40))
    lengths = np.array(draw(st.lists(st.floats(0.5, 40.0), min_size=n - 1, max_size=n - 1)))
    # tan(turn / 2) <= shorter neighbour / (5 reach): each end shortens a segment by <= 20 %.
    shorter = np.minimum(lengths[:-1], lengths[1:])
    fractions = np.array(draw(st.lists(st.floats(-1.0, 1.0), min_size=n - 2, max_size=n - 2)))
    turns = 2.0 * np.arctan(fractions * shorter / (5.0 * reach))
    turns = np.minimum(turns, np.radians(90.0))
    total = np.abs(turns).sum()
    if total > np.radians(150.0):
        turns *= np.radians(150.0) / total
    heading = draw(st.floats(-math.pi, math.pi)) + np.concatenate(([0.0], np.cumsum(turns)))
    start = np.array([draw(st.floats(-5e4, 5e4)), draw(st.floats(-5e4, 5e4))])
    steps = lengths[:, None] * np.c_[np.cos(heading), np.sin(heading)]
    points = start + np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    return ReferenceLine(points, d_min, d_max), m


def road_samples(draw, line: ReferenceLine, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """n (s, d) inside the frame: along the whole line, across the whole band."""
    s = np.array(draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n))) * line.length
    d = line.d_min + np.array(draw(st.lists(st.floats(1e-9, 1 - 1e-9), min_size=n, max_size=n))) * (
        line.d_max - line.d_min
    )
    return s, d


@settings(max_examples=150, deadline=None)
@given(road=roads(), data=st.data())
def test_road_to_world_to_road_is_the_identity_inside_the_frame(road, data):
    line, _ = road
    s, d = road_samples(data.draw, line)
    x, y = line.to_world(s, d)
    back = line.to_road(x, y)
    assert np.all(back.status == INSIDE)
    np.testing.assert_allclose(back.s, s, rtol=0, atol=ROUND_TRIP_M)
    np.testing.assert_allclose(back.d, d, rtol=0, atol=ROUND_TRIP_M)


@settings(max_examples=150, deadline=None)
@given(road=roads(), data=st.data())
def test_world_to_road_to_world_is_the_identity_wherever_a_point_has_a_road_position(road, data):
    line, _ = road
    # World points anywhere around the line, many of them outside its frame.
    lo, hi = line.points.min(axis=0) - 50.0, line.points.max(axis=0) + 50.0
    u = np.array(data.draw(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1)), min_size=64, max_size=64)))
    x, y = (lo + u * (hi - lo)).T
    road_points = line.to_road(x, y)
    inside = road_points.status == INSIDE
    assert np.all((road_points.d[inside] >= line.d_min) & (road_points.d[inside] <= line.d_max))
    bx, by = line.to_world(road_points.s[inside], road_points.d[inside])
    np.testing.assert_allclose(bx, x[inside], rtol=0, atol=ROUND_TRIP_M)
    np.testing.assert_allclose(by, y[inside], rtol=0, atol=ROUND_TRIP_M)


@settings(max_examples=100, deadline=None)
@given(
    radius=st.floats(40.0, 3000.0),
    spacing=st.floats(0.5, 20.0),
    arc_deg=st.floats(5.0, 150.0),
    left=st.booleans(),
    data=st.data(),
)
def test_arc_length_and_offset_on_a_circle_of_known_radius(radius, spacing, arc_deg, left, data):
    """A circle sampled every `spacing` m: a point at angle phi and radius r from the centre has
    s = radius * phi and d = +-(r - radius) (right is outward on a left turn), to within the
    polygon's own departure from the circle: the chords' shortfall in length, radius phi D^2 / 24,
    and their sagitta, (radius + reach) D^2 / 8, D the angle between points."""
    m = np.array([-5.5, -1.83, 1.83, 5.5])
    d_min, d_max = band_of(m)
    spacing = max(spacing, radius * math.radians(arc_deg) / 1000)  # at most 1,000 points: a quick test
    spacing = max(spacing, (d_max - d_min) / rl.MAX_POINTS_PER_BAND)  # and no denser than a line may be
    step = spacing / radius
    phi = step * np.arange(max(3, int(math.radians(arc_deg) / step) + 1))
    side = 1.0 if left else -1.0
    line = ReferenceLine(np.c_[radius * np.sin(phi), side * (radius - radius * np.cos(phi))], d_min, d_max)
    sagitta = (radius + d_max) * step**2 / 8
    n = 32
    # clear of the end caps, which stand square to the first and last chords, not radial
    angle = step + np.array(data.draw(st.lists(st.floats(0, 1), min_size=n, max_size=n))) * (phi[-1] - 2 * step)
    d = (d_min + sagitta) + np.array(data.draw(st.lists(st.floats(0, 1), min_size=n, max_size=n))) * (
        d_max - d_min - 2 * sagitta
    )
    r = radius + side * d
    points = line.to_road(r * np.sin(angle), side * (radius - r * np.cos(angle)))
    assert np.all(points.status == INSIDE)
    assert np.all(np.abs(points.s - radius * angle) <= radius * angle * step**2 / 24 + sagitta + 1e-9)
    assert np.all(np.abs(points.d - d) <= sagitta + 1e-9)


@settings(max_examples=100, deadline=None)
@given(
    road=roads(),
    angle=st.floats(-math.pi, math.pi),
    shift=st.tuples(st.floats(-1e5, 1e5), st.floats(-1e5, 1e5)),
    data=st.data(),
)
def test_a_rotated_and_shifted_scene_has_the_same_road_positions(road, angle, shift, data):
    line, _ = road
    s, d = road_samples(data.draw, line)
    x, y = line.to_world(s, d)
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    moved = ReferenceLine(line.points @ rotation.T + shift, line.d_min, line.d_max)
    mx, my = (np.c_[x, y] @ rotation.T + shift).T
    there = moved.to_road(mx, my)
    assert np.all(there.status == INSIDE)
    np.testing.assert_allclose(there.s, s, rtol=0, atol=1e-6)
    np.testing.assert_allclose(there.d, d, rtol=0, atol=1e-6)
    # ... and the way back lands on the moved points.
    bx, by = moved.to_world(there.s, there.d)
    np.testing.assert_allclose(np.c_[bx, by], np.c_[mx, my], rtol=0, atol=1e-6)


@settings(max_examples=300, deadline=None)
@given(
    points=st.lists(
        st.tuples(st.floats(-1e3, 1e3, allow_nan=False), st.floats(-1e3, 1e3, allow_nan=False)), min_size=0, max_size=30
    ),
    m=markings(),
    probes=st.lists(st.tuples(st.floats(-2e3, 2e3), st.floats(-2e3, 2e3)), min_size=1, max_size=8),
)
def test_any_polyline_is_a_road_frame_or_refused_with_a_reason_and_any_point_gets_a_status(points, m, probes):
    """Whatever a client sends: a ReferenceLineError (never another exception) or a frame in which
    any finite point converts without error, to a position or to OUTSIDE."""
    try:
        line = ReferenceLine(points, *band_of(m))
    except ReferenceLineError as exc:
        assert str(exc) and exc.field.startswith("reference_line")
        return
    x, y = np.array(probes).T
    road_points = line.to_road(x, y)
    inside = road_points.status == INSIDE
    assert np.all(np.isfinite(road_points.s[inside])) and np.all(np.isnan(road_points.s[~inside]))
    for px, py in np.array(probes)[~inside]:
        reason, words = line.describe(px, py)
        assert reason in ("before", "after", "far", "overlap") and words
