"""WS /v1/stream as scenes, in process: each frame's tracks are one scene, its warming-up tracks the
context of a model with surroundings from their first frame, and the answer that of the same scene
sent over REST."""

from __future__ import annotations

import json

import numpy as np
import pytest
from world_scene import MODEL_MARKINGS, arc_line, arc_world

from app.core.contract import DT_S, HISTORY_STEPS
from app.predictor import Predictor
from app.render import ANSWER_DECIMALS
from app.schemas import StreamAnswer, StreamFrame
from app.stream import StreamState

STEP_M = 10.0**-ANSWER_DECIMALS + 1e-6  # one rounding step: stream and REST each round to the mm
LANE_M = 3.6576
LAST = 54  # the frame compared: a and b ready since frame 49
LATE = 40  # c's first frame: warming up at LAST, seen for 15 frames
# lane, speed m/s, y at frame 0, lateral drift m/s
VEHICLES = {
    "a": (2, 15.0, 100.0, 0.0),
    "b": (3, 20.0, 60.0, 0.2),
    "c": (2, 14.0, 100.0 + 15.0 * DT_S * LATE + 12.0, 0.0),
}


@pytest.fixture(scope="module")
def scene_predictor(untrained_scene_model) -> Predictor:
    return Predictor(untrained_scene_model[0])


def position(track: str, k: int) -> tuple[float, float]:
    """Road-aligned position of `track` at frame k (c: 12 m ahead of a when it appears at LATE)."""
    lane, speed, y0, drift = VEHICLES[track]
    first = LATE if track == "c" else 0
    return round((lane + 0.4) * LANE_M + drift * DT_S * k, 4), round(y0 + speed * DT_S * (k - first), 4)


def in_frame(track: str, k: int, late: bool) -> bool:
    return track != "c" or (late and k >= LATE)


def stream_answer(client, tracks: str = "abc", late: bool = True, to_world=None, road=None) -> dict:
    """The answer to frame LAST of a stream of `tracks` (c from frame LATE on, if `late`)."""
    with client.websocket_connect("/v1/stream") as ws:
        for k in range(LAST + 1):
            samples = []
            for tid in tracks:
                if in_frame(tid, k, late):
                    x, y = position(tid, k) if to_world is None else to_world(*position(tid, k))
                    samples.append({"track_id": tid, "x": x, "y": y})
            message = {"t": round(DT_S * k, 6), "tracks": samples}
            if k == 0 and road is not None:
                message["road"] = road
            ws.send_text(json.dumps(message))
            answer = ws.receive_json()
    StreamAnswer.model_validate(answer)
    return answer


def rest_body(tracks: str = "ab", context: str = "c", to_world=None) -> dict:
    """The same scene at frame LAST as one request: the ready tracks' 50 steps, c's 15 as context."""

    def history(tid: str, first: int) -> dict:
        points = [position(tid, k) for k in range(first, LAST + 1)]
        if to_world is not None:
            points = [to_world(*p) for p in points]
        x, y = zip(*points, strict=True)
        return {"track_id": tid, "x": list(x), "y": list(y)}

    return {
        "tracks": [history(tid, LAST - HISTORY_STEPS + 1) for tid in tracks],
        "context": [history(tid, LATE) for tid in context],
    }


def assert_same_predictions(streamed: list[dict], posted: list[dict]) -> None:
    assert [p["track_id"] for p in streamed] == [p["track_id"] for p in posted]
    for s, p in zip(streamed, posted, strict=True):
        for name, probability in s["intention"].items():
            assert probability == pytest.approx(p["intention"][name], abs=1e-5)
        for sm, pm in zip(s["modes"], p["modes"], strict=True):
            assert sm["intention"] == pm["intention"]
            for key in ("x", "y", "sigma_x", "sigma_y"):
                np.testing.assert_allclose(sm[key], pm[key], atol=STEP_M, err_msg=key)


def test_the_stream_answers_as_rest_with_the_warming_up_track_as_context(make_client, scene_predictor):
    client = make_client(served=scene_predictor)
    answer = stream_answer(client)
    assert answer["warming_up"] == ["c"]
    posted = client.post("/v1/predict", json=rest_body())
    assert posted.status_code == 200, posted.text
    assert_same_predictions(answer["predictions"], posted.json()["predictions"])


def test_a_warming_up_track_is_a_neighbour_from_its_first_frame(make_client, scene_predictor):
    client = make_client(served=scene_predictor)
    with_c = stream_answer(client)["predictions"]
    without_c = stream_answer(client, late=False)["predictions"]
    a_with, a_without = (np.array(p[0]["modes"][0]["y"] + p[0]["modes"][0]["x"]) for p in (with_c, without_c))
    assert np.abs(a_with - a_without).max() > 5e-3  # c, 12 m ahead of a since frame LATE, is a's leader
    posted = client.post("/v1/predict", json=rest_body(context=""))
    assert_same_predictions(without_c, posted.json()["predictions"])


def test_an_eight_feature_model_ignores_the_warming_up_tracks(client):
    with_c, without_c = stream_answer(client), stream_answer(client, late=False)
    assert with_c["predictions"] == without_c["predictions"]
    assert (with_c["warming_up"], without_c["warming_up"]) == (["c"], [])


def test_the_world_stream_answers_as_the_world_request_with_context(make_client, scene_predictor):
    radius = 700.0
    road = {"reference_line": arc_line(radius, 400.0, 2.0), "lane_markings": MODEL_MARKINGS}

    def to_world(d: float, s: float) -> tuple[float, float]:
        x, y = arc_world(np.array(s), np.array(d), radius)
        return round(float(x), 4), round(float(y), 4)

    client = make_client(served=scene_predictor)
    answer = stream_answer(client, to_world=to_world, road=road)
    posted = client.post("/v1/predict", json={**rest_body(to_world=to_world), "road": road})
    assert posted.status_code == 200, posted.text
    assert_same_predictions(answer["predictions"], posted.json()["predictions"])


# StreamState alone ---------------------------------------------------------------------------------


def frame(t: float, **tracks: tuple[float, float]) -> StreamFrame:
    samples = [{"track_id": tid, "x": x, "y": y} for tid, (x, y) in tracks.items()]
    return StreamFrame.model_validate({"t": t, "tracks": samples})


def test_the_context_grid_holds_a_warming_up_tracks_samples_nan_before():
    state = StreamState(np.array(MODEL_MARKINGS), max_tracks=8, track_timeout_s=1.0, with_context=True)
    for k in range(HISTORY_STEPS + 5):
        tracks = {"a": (5.0, 1.5 * k)}
        if k >= HISTORY_STEPS - 3:
            tracks["late"] = (9.0, 100.0 + 2.0 * k)
        update = state.apply(frame(round(DT_S * k, 6), **tracks))
    assert update.ready == ["a"] and update.warming_up == ["late"]
    seen = 8  # frames HISTORY_STEPS - 3 .. HISTORY_STEPS + 4
    assert update.context_x.shape == update.context_y.shape == (1, HISTORY_STEPS)
    assert np.isnan(update.context_y[0, :-seen]).all() and np.isnan(update.context_x[0, :-seen]).all()
    ks = np.arange(HISTORY_STEPS + 5 - seen, HISTORY_STEPS + 5)
    np.testing.assert_allclose(update.context_y[0, -seen:], 100.0 + 2.0 * ks, atol=1e-9)
    np.testing.assert_allclose(update.context_x[0, -seen:], 9.0)


def test_without_context_the_warming_up_tracks_are_not_read_off_the_grid():
    state = StreamState(np.array(MODEL_MARKINGS), max_tracks=8, track_timeout_s=1.0)
    update = state.apply(frame(0.0, a=(5.0, 1.0), b=(9.0, 20.0)))
    assert update.warming_up == ["a", "b"]
    assert update.context_x.shape == (0, HISTORY_STEPS)
