"""StreamState alone: windows on the model's 10 Hz grid whatever the frame timing."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.contract import DT_S, HISTORY_STEPS
from app.errors import InvalidInput, OutOfOrder
from app.schemas import StreamFrame
from app.stream import MAX_SAMPLES_PER_TRACK, StreamState

ROAD = np.array([0.0, 3.66, 7.32, 10.98])


def state(**kwargs) -> StreamState:
    return StreamState(ROAD, max_tracks=kwargs.pop("max_tracks", 8), track_timeout_s=kwargs.pop("timeout", 1.0))


def at(t: float, x: float = 5.0, y: float | None = None, track_id: str = "a", **extra) -> StreamFrame:
    y = 15.0 * t if y is None else y  # 15 m/s
    return StreamFrame.model_validate({"t": t, "tracks": [{"track_id": track_id, "x": x, "y": y}], **extra})


@pytest.mark.parametrize(
    ("case", "times"),
    [
        ("10 Hz", DT_S * np.arange(60)),
        ("20 Hz", DT_S / 2 * np.arange(120)),
        ("jittered 10 Hz", DT_S * np.arange(60) + np.random.default_rng(0).uniform(-0.02, 0.02, 60)),
        ("10 Hz, a frame missing", np.delete(DT_S * np.arange(60), 45)),
    ],
)
def test_the_window_is_resampled_onto_the_10_hz_grid(case, times):
    s = state()
    for t in times:
        update = s.apply(at(float(t)))
    t_last = float(times[-1])
    grid = t_last - DT_S * np.arange(HISTORY_STEPS - 1, -1, -1)
    assert update.ready == ["a"], case
    np.testing.assert_allclose(update.y[0], 15.0 * grid, atol=1e-9)  # linear motion: exact
    np.testing.assert_allclose(update.x[0], 5.0)


@pytest.mark.parametrize(("hz", "ready_at_frame"), [(10, 50), (25, 123)])
def test_a_track_is_ready_once_its_samples_span_the_history(hz, ready_at_frame):
    s = state()
    first_ready = None
    for k in range(150):
        if s.apply(at(k / hz)).ready and first_ready is None:
            first_ready = k + 1
    # 50 frames span 4.9 s at 10 Hz; at 25 Hz 4.85 s (half a step of tolerance) needs 4.88 s, frame 123
    assert first_ready == ready_at_frame


def _two_tracks_named_a(t: float) -> StreamFrame:
    tracks = [{"track_id": "a", "x": 5.0, "y": 15.0 * t}, {"track_id": "a", "x": 8.0, "y": 15.0 * t}]
    return StreamFrame.model_validate({"t": t, "tracks": tracks})


@pytest.mark.parametrize(
    ("bad", "error", "field"),
    [
        (at(1.0), OutOfOrder, "t"),
        (at(2.0, lane_markings=[0.0, 3.0, 2.0]), InvalidInput, "lane_markings"),
        (_two_tracks_named_a(2.0), InvalidInput, "tracks[1].track_id"),
    ],
    ids=["time not later", "bad lane markings", "duplicate track id"],
)
def test_a_refused_frame_leaves_the_state_untouched(bad, error, field):
    s = state()
    s.apply(at(1.0))
    with pytest.raises(InvalidInput) as caught:
        s.apply(bad)
    assert type(caught.value) is error and caught.value.field == field  # exactly this error, not a subclass
    assert s.last_t == 1.0 and s.road is None
    assert s.apply(at(1.1)).warming_up == ["a"]


def test_off_road_and_capacity_refuse_single_tracks():
    s = state(max_tracks=1)
    update = s.apply(at(0.0, x=50.0, track_id="off"))
    assert [e.track_id for e in update.rejected] == ["off"] and s.track_count == 0
    s.apply(at(0.1, track_id="a"))
    update = s.apply(at(0.2, track_id="b"))
    assert [(e.code, e.track_id) for e in update.rejected] == [("too_many_tracks", "b")]


def test_tracks_drop_after_the_timeout_of_frame_time():
    s = state(timeout=1.0)
    s.apply(at(0.0, track_id="a"))
    assert s.apply(at(1.0, track_id="b")).dropped == []  # unseen for exactly the timeout: kept
    assert s.apply(at(1.05, track_id="b")).dropped == ["a"]
    assert s.track_count == 1


def test_samples_per_track_are_bounded():
    s = state()
    for k in range(3 * MAX_SAMPLES_PER_TRACK):
        s.apply(at(k * 0.001))  # 1 kHz: far more than a window's samples
    assert len(s._tracks["a"].t) <= MAX_SAMPLES_PER_TRACK
