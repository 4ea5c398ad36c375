"""The windows' on-road rule is the core's (app.core.road.off_road), the one the service refuses
tracks by, not a copy of it: change the core's rule and the windows follow."""

from __future__ import annotations

import numpy as np

from app.core import road
from app.core.contract import DT_S
from training.data.tracks import Recording, Road, Track
from training.data.windows import build_windows

MARKINGS = tuple(float(m) for m in np.arange(7) * 3.66)  # 6 lanes


def _recording(x: np.ndarray) -> Recording:
    track = Track(vehicle_id=1, first_frame=1, x=x, y=25.0 * DT_S * np.arange(x.size), lane_id=np.zeros(x.size, int))
    return Recording(source="hand-made", road=Road("six", MARKINGS), tracks=[track])


def _hugging_the_right_edge() -> np.ndarray:
    """200 steps in the rightmost lane whose last 50 lie 0.5 m past the right edge: on the road
    within the core's margin (road.OFF_ROAD_MARGIN_M, 1 m)."""
    x = np.full(200, MARKINGS[-1] - 1.83)
    x[150:] = MARKINGS[-1] + 0.5
    return x


def test_windows_past_the_edge_but_within_the_margin_are_kept():
    windows = build_windows([_recording(_hugging_the_right_edge())])
    assert len(windows) == 11 and windows.meta["windows_off_road_dropped"] == 0


def test_the_windows_follow_the_cores_rule(monkeypatch):
    def no_margin(x: np.ndarray, markings: np.ndarray) -> np.ndarray:
        return (x < markings[0]) | (x > markings[-1])

    monkeypatch.setattr(road, "off_road", no_margin)
    windows = build_windows([_recording(_hugging_the_right_edge())])
    # 11 windows end at steps 49, 59, ..., 149; the 5 ending after 99 see step 150 in their future
    assert len(windows) == 6 and windows.meta["windows_off_road_dropped"] == 5
