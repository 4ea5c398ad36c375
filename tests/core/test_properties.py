"""Property-based tests of the numeric core: any finite input of the right shape gives finite
output of the right shape; anything else raises the documented error."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from app.core import features, kinematics, road
from app.core.contract import HISTORY_STEPS, HORIZON_STEPS, N_FEATURES

# Positions a perception stack could send: within a kilometre laterally and 100 km along the road.
lateral = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
longitudinal = st.floats(-1e5, 1e5, allow_nan=False, allow_infinity=False)
n_tracks = st.integers(1, 6)


@st.composite
def markings(draw):
    """Sorted, strictly increasing lane markings: 2..9 lines, lanes 2.5..5 m wide."""
    widths = draw(st.lists(st.floats(2.5, 5.0), min_size=1, max_size=8))
    start = draw(st.floats(-50.0, 50.0))
    return np.concatenate(([start], start + np.cumsum(widths)))


@settings(max_examples=200, deadline=None)
@given(data=st.data(), n=n_tracks)
def test_any_finite_history_gives_finite_features_of_the_contract_shape(data, n):
    x = data.draw(hnp.arrays(np.float64, (n, HISTORY_STEPS), elements=lateral))
    y = data.draw(hnp.arrays(np.float64, (n, HISTORY_STEPS), elements=longitudinal))
    m = data.draw(markings())
    tracks = features.smooth_tracks(x, y)
    f = features.intention_features(tracks, m)
    assert f.shape == (n, HISTORY_STEPS, N_FEATURES)
    assert np.all(np.isfinite(f))
    lane = features.current_lane_of(tracks, m)
    assert np.all((lane >= 0) & (lane < m.size - 1))


@settings(max_examples=200, deadline=None)
@given(data=st.data(), n=n_tracks)
def test_any_finite_outputs_give_finite_positions_of_the_horizon_shape(data, n):
    a_y = data.draw(hnp.arrays(np.float64, (n, HORIZON_STEPS), elements=st.floats(-20, 20)))
    x_dev = data.draw(hnp.arrays(np.float64, (n, HORIZON_STEPS), elements=st.floats(-10, 10)))
    y0 = data.draw(hnp.arrays(np.float64, (n,), elements=longitudinal))
    v0 = data.draw(hnp.arrays(np.float64, (n,), elements=st.floats(-5, 60)))
    centre = data.draw(hnp.arrays(np.float64, (n,), elements=lateral))
    y = kinematics.integrate_longitudinal(y0, v0, a_y, 0.1)
    x = kinematics.lateral_positions(x_dev, centre)
    assert y.shape == x.shape == (n, HORIZON_STEPS)
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(x))


@settings(max_examples=100, deadline=None)
@given(
    values=hnp.arrays(
        np.float64,
        (2, HISTORY_STEPS),
        elements=st.one_of(st.just(np.nan), st.just(np.inf), st.just(-np.inf), lateral),
    ).filter(lambda a: not np.all(np.isfinite(a)))
)
def test_non_finite_positions_raise_the_documented_error(values):
    for x, y, field in ((values, np.zeros_like(values), "x"), (np.zeros_like(values), values, "y")):
        try:
            features.smooth_tracks(x, y)
        except features.FeatureInputError as exc:
            assert exc.field == field
        else:
            raise AssertionError("non-finite positions were accepted")


@settings(max_examples=200, deadline=None)
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=8))
def test_markings_are_accepted_exactly_when_finite_sorted_and_at_least_two(values):
    arr = np.asarray(values, dtype=np.float64)
    valid = arr.size >= 2 and bool(np.all(np.isfinite(arr))) and bool(np.all(np.diff(arr) > 0))
    try:
        out = road.validate_markings(values)
    except road.RoadGeometryError:
        assert not valid
    else:
        assert valid and out.shape == (arr.size,)


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_on_road_check_agrees_with_the_margin(data):
    m = data.draw(markings())
    x = data.draw(hnp.arrays(np.float64, (HISTORY_STEPS,), elements=lateral))
    inside = np.all((x >= m[0] - road.OFF_ROAD_MARGIN_M) & (x <= m[-1] + road.OFF_ROAD_MARGIN_M))
    try:
        road.check_on_road(x, m)
    except road.RoadGeometryError:
        assert not inside
    else:
        assert inside
