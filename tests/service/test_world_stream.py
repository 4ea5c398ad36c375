"""WS /v1/stream with a road in world coordinates, in process: set once by the first frame, every
answer in the world and equal to REST's, and the frames and tracks it refuses."""

from __future__ import annotations

import json

import numpy as np
from world_scene import MODEL_MARKINGS, arc_line, arc_world, road_track

from app.core.contract import DT_S, HISTORY_STEPS
from app.render import ANSWER_DECIMALS
from app.schemas import StreamAnswer

RADIUS_M = 600.0
LINE = arc_line(RADIUS_M, 700.0, 2.0, left=False)  # a right-hand curve this time
ROAD = {"reference_line": LINE, "lane_markings": MODEL_MARKINGS}
STEP_M = 10.0**-ANSWER_DECIMALS + 1e-6  # one rounding step: stream and REST each round to the mm

VEHICLES = {"a": (1, 15.0, 60.0), "b": (5, 24.0, 150.0)}  # lane, speed m/s, s at the first frame


def world_position(track: str, k: int) -> tuple[float, float]:
    """Track `track` at frame k: lane keeping on the curve at constant speed."""
    lane, speed, s0 = VEHICLES[track]
    d, s = road_track(lane, speed, s0 + speed * DT_S * k)
    x, y = arc_world(s[0], d[0], RADIUS_M, left=False)
    return round(float(x), 4), round(float(y), 4)


def frame(k: int, tracks: str = "ab", **extra) -> dict:
    positions = {tid: world_position(tid, k) for tid in tracks}
    return {
        "t": round(DT_S * k, 6),
        "tracks": [{"track_id": tid, "x": x, "y": y} for tid, (x, y) in positions.items()],
        **extra,
    }


def send(ws, message: dict) -> dict:
    ws.send_text(json.dumps(message))
    return ws.receive_json()


def rest_body(last_k: int) -> dict:
    """The windows the stream holds at frame last_k, as one REST request on the same road."""
    tracks = []
    for tid in VEHICLES:
        x, y = zip(*(world_position(tid, k) for k in range(last_k - HISTORY_STEPS + 1, last_k + 1)), strict=True)
        tracks.append({"track_id": tid, "x": list(x), "y": list(y)})
    return {"tracks": tracks, "road": ROAD}


def test_a_road_on_the_first_frame_puts_the_whole_connection_in_world_coordinates(client):
    with client.websocket_connect("/v1/stream") as ws:
        for k in range(HISTORY_STEPS + 3):
            answer = send(ws, frame(k, road=ROAD) if k == 0 else frame(k))
            StreamAnswer.model_validate(answer)
            if k < HISTORY_STEPS - 1:
                assert answer["warming_up"] == ["a", "b"]
    rest = client.post("/v1/predict", json=rest_body(HISTORY_STEPS + 2)).json()["predictions"]
    for streamed, posted in zip(answer["predictions"], rest, strict=True):
        assert streamed["track_id"] == posted["track_id"]
        for key in ("x", "y"):
            np.testing.assert_allclose(streamed["trajectory"][key], posted["trajectory"][key], atol=STEP_M)
    # ... and world coordinates they are: the last predicted point of a lane keeper lies near its
    # lane on the curve, 5 s (75 m for a) ahead.
    lane, speed, s0 = VEHICLES["a"]
    last = answer["predictions"][0]["trajectory"]
    x, y = arc_world(s0 + speed * DT_S * (HISTORY_STEPS + 2) + 5.0 * speed, (lane + 0.5) * 3.6576, RADIUS_M, left=False)
    assert np.hypot(last["x"][-1] - x, last["y"][-1] - y) < 15.0  # the untrained model's speeds are loose


def test_the_road_is_fixed_once_set_and_its_refusals_keep_the_connection(client):
    with client.websocket_connect("/v1/stream") as ws:
        assert send(ws, frame(0, road=ROAD))["warming_up"] == ["a", "b"]
        assert send(ws, frame(1, road=ROAD))["warming_up"] == ["a", "b"]  # the same road again: fine
        other = {"reference_line": LINE[:200], "lane_markings": MODEL_MARKINGS}
        error = send(ws, frame(2, road=other))["error"]
        assert (error["code"], error["field"]) == ("invalid_input", "road")
        assert "cannot change" in error["message"]
        error = send(ws, frame(2, lane_markings=[0.0, 3.66, 7.32]))["error"]
        assert (error["code"], error["field"]) == ("invalid_input", "lane_markings")
        assert send(ws, frame(2))["warming_up"] == ["a", "b"]  # the refused frames left no trace


def test_a_road_after_road_aligned_frames_is_refused(client):
    with client.websocket_connect("/v1/stream") as ws:
        assert send(ws, {"t": 0.0, "tracks": [{"track_id": "a", "x": 5.0, "y": 10.0}]})["warming_up"] == ["a"]
        error = send(ws, frame(1, road=ROAD))["error"]
        assert (error["code"], error["field"]) == ("invalid_input", "road")
        assert "first frame" in error["message"]


def test_a_bad_road_on_the_first_frame_is_refused_and_can_be_sent_again(client):
    with client.websocket_connect("/v1/stream") as ws:
        error = send(ws, frame(0, road={"reference_line": [LINE[0], LINE[0], LINE[1]]}))["error"]
        assert (error["code"], error["field"]) == ("invalid_input", "road.reference_line[1]")
        assert send(ws, frame(0, road=ROAD))["warming_up"] == ["a", "b"]


def test_a_track_off_the_line_is_refused_alone_naming_it(client):
    with client.websocket_connect("/v1/stream") as ws:
        send(ws, frame(0, road=ROAD))
        message = frame(1)
        message["tracks"].append({"track_id": "far", "x": 0.0, "y": 500.0})  # 500 m off a right-hand curve
        ws.send_text(json.dumps(message))
        error = ws.receive_json()["error"]
        assert (error["field"], error["track_id"]) == ("tracks[2]", "far")
        assert "outside the band" in error["message"]
        assert ws.receive_json()["warming_up"] == ["a", "b"]  # the frame's answer follows
