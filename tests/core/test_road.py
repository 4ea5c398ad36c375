"""Road geometry from lane markings."""

import numpy as np
import pytest

from app.core import road
from app.core.contract import KEEP, LEFT, RIGHT

MARKINGS = np.array([0.0, 3.66, 7.32, 10.98])  # three lanes


@pytest.mark.parametrize(
    ("markings", "reason"),
    [
        ([0.0], "at least two"),
        ([], "at least two"),
        ([0.0, 7.32, 3.66], "strictly increasing"),
        ([0.0, 3.66, 3.66], "strictly increasing"),
        ([0.0, float("nan")], "finite"),
        ([[0.0, 3.66]], "flat list"),
    ],
)
def test_impossible_markings_are_refused_with_the_reason(markings, reason):
    with pytest.raises(road.RoadGeometryError, match=reason) as info:
        road.validate_markings(markings)
    assert info.value.field == "lane_markings"


def test_lanes_centres_and_nearest_marking():
    x = np.array([0.5, 1.83, 3.0, 5.49, 10.9])
    assert road.current_lane(x, MARKINGS).tolist() == [0, 0, 0, 1, 2]
    assert np.allclose(road.lane_centres(MARKINGS), [1.83, 5.49, 9.15])
    assert np.allclose(road.nearest_marking(x, MARKINGS), [0.0, 0.0, 3.66, 3.66, 10.98])


def test_target_lane_left_is_towards_smaller_x_and_clamped_at_the_edges():
    lane = np.array([1, 1, 1, 0, 2])
    intention = np.array([KEEP, LEFT, RIGHT, LEFT, RIGHT])
    assert road.target_lane(lane, intention, MARKINGS).tolist() == [1, 0, 2, 0, 2]
    assert np.allclose(road.target_centre(lane, intention, MARKINGS), [5.49, 1.83, 9.15, 1.83, 9.15])


def test_track_outside_the_road_is_named():
    road.check_on_road(np.array([-0.9, 11.9]), MARKINGS)  # within the margin
    with pytest.raises(road.RoadGeometryError, match="outside the road") as info:
        road.check_on_road(np.array([5.0, 13.0]), MARKINGS, field="tracks[2].x")
    assert info.value.field == "tracks[2].x"


def test_off_road_marks_each_position_beyond_the_margin():
    left, right, margin = MARKINGS[0], MARKINGS[-1], road.OFF_ROAD_MARGIN_M
    x = np.array([left - margin - 0.1, left - margin + 0.1, 5.0, right + margin - 0.1, right + margin + 0.1])
    assert road.off_road(x, MARKINGS).tolist() == [True, False, False, False, True]
    assert road.off_road(np.float64(right + margin + 0.5), MARKINGS)
