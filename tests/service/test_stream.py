"""WS /v1/stream in process: warm-up, predictions, dropped tracks, and errors that keep the connection."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.core.contract import DT_S, HISTORY_STEPS
from app.render import ANSWER_DECIMALS
from app.schemas import StreamAnswer

# Answers give positions to the millimetre; 1e-6 m more for float noise between batch compositions.
ROUNDING_M = 0.5 * 10.0**-ANSWER_DECIMALS + 1e-6

LANE_M = 3.6576
T0 = 100.0


def frame_time(k: int) -> float:
    return round(T0 + DT_S * k, 6)


def position(track: str, k: int) -> tuple[float, float]:
    """Track `track` at frame k: its own lane, 15 m/s, a slight drift."""
    lane = "abcdef".index(track)
    return (lane + 0.4) * LANE_M + 0.01 * k, 50.0 * lane + 1.5 * k


def frame(k: int, tracks: str, **extra) -> dict:
    return {
        "t": frame_time(k),
        "tracks": [{"track_id": tid, "x": position(tid, k)[0], "y": position(tid, k)[1]} for tid in tracks],
        **extra,
    }


def send(ws, message: dict | str) -> dict:
    ws.send_text(message if isinstance(message, str) else json.dumps(message))
    return ws.receive_json()


def window(track: str, last_k: int) -> tuple[np.ndarray, np.ndarray]:
    ks = range(last_k - HISTORY_STEPS + 1, last_k + 1)
    x, y = zip(*(position(track, k) for k in ks), strict=True)
    return np.array([x]), np.array([y])


def test_predictions_from_the_50th_frame_on_warming_up_before(client, predictor):
    with client.websocket_connect("/v1/stream") as ws:
        for k in range(55):
            answer = send(ws, frame(k, "abc"))
            StreamAnswer.model_validate(answer)
            assert answer["t"] == frame_time(k)
            if k < HISTORY_STEPS - 1:
                assert (answer["predictions"], answer["warming_up"]) == ([], ["a", "b", "c"]), k
                continue
            assert [p["track_id"] for p in answer["predictions"]] == ["a", "b", "c"], k
            assert answer["warming_up"] == []
            if k in (HISTORY_STEPS - 1, 54):
                want = predictor.predict(*window("b", k))
                got = answer["predictions"][1]
                best = int(want.best[0])
                np.testing.assert_allclose(got["trajectory"]["x"], want.mode_x[0, best], atol=ROUNDING_M)
                np.testing.assert_allclose(got["trajectory"]["y"], want.mode_y[0, best], atol=ROUNDING_M)


def test_a_dropped_track_stops_being_predicted_and_warms_up_again(make_client, wait_until):
    client = make_client(stream_track_timeout_s=1.0)
    with client.websocket_connect("/v1/stream") as ws:
        for k in range(50):
            answer = send(ws, frame(k, "ab"))
        assert [p["track_id"] for p in answer["predictions"]] == ["a", "b"]
        assert "trajpred_stream_tracks 2.0" in client.get("/metrics").text
        for k in range(50, 62):  # b gone for 1.2 s > the 1 s timeout
            answer = send(ws, frame(k, "a"))
            assert [p["track_id"] for p in answer["predictions"]] == ["a"]
        assert "trajpred_stream_tracks 1.0" in client.get("/metrics").text
        answer = send(ws, frame(62, "ab"))
        assert [p["track_id"] for p in answer["predictions"]] == ["a"]
        assert answer["warming_up"] == ["b"]  # its window was dropped with it
    # The server ends the connection after the client has closed it (its reader task sees the
    # close, then the handler counts the tracks out): the gauges reach 0 soon after, not at once.
    wait_until(lambda: "trajpred_stream_tracks 0.0" in client.get("/metrics").text)
    wait_until(lambda: "trajpred_open_streams 0.0" in client.get("/metrics").text)


def test_a_short_gap_keeps_the_window(client, predictor):
    with client.websocket_connect("/v1/stream") as ws:
        for k in range(50):
            send(ws, frame(k, "ab"))
        for k in range(50, 53):  # b missed three frames: 0.3 s < the timeout
            send(ws, frame(k, "a"))
        answer = send(ws, frame(53, "ab"))
        assert [p["track_id"] for p in answer["predictions"]] == ["a", "b"]
        # b's positions are linear in k, so interpolating over the gap restores the true window
        want = predictor.predict(*window("b", 53))
        best_y = answer["predictions"][1]["modes"][0]["y"]
        np.testing.assert_allclose(best_y, want.mode_y[0, want.best[0]], atol=ROUNDING_M)


def test_a_frame_not_later_than_the_last_is_an_error_and_the_connection_stays(client):
    with client.websocket_connect("/v1/stream") as ws:
        send(ws, frame(10, "a"))
        for k in (10, 9):
            error = send(ws, frame(k, "a"))["error"]
            assert (error["code"], error["field"]) == ("out_of_order", "t")
        answer = send(ws, frame(11, "a"))
        assert answer["warming_up"] == ["a"]


GOOD = {"t": 1.0, "tracks": [{"track_id": "a", "x": 5.0, "y": 10.0}]}

BAD_MESSAGES = [
    # (case, message, error code, field named)
    ("malformed JSON", '{"t": 1.0, "tracks": [', "invalid_json", "message"),
    ("not an object", "[1, 2]", "invalid_input", "message"),
    ("t not a number", {**GOOD, "t": "soon"}, "invalid_input", "t"),
    ("x a string", {**GOOD, "tracks": [{"track_id": "a", "x": "5.0", "y": 10.0}]}, "invalid_input", "tracks[0].x"),
    ("y NaN", json.dumps(GOOD).replace("10.0", "NaN"), "invalid_input", "tracks[0].y"),
    (
        "track id a number",
        {**GOOD, "tracks": [{"track_id": 7, "x": 5.0, "y": 1.0}]},
        "invalid_input",
        "tracks[0].track_id",
    ),
    ("no tracks", {"t": 1.0}, "invalid_input", "tracks"),
    ("unknown field", {**GOOD, "speed": 3}, "invalid_input", "speed"),
    ("unsorted lane markings", {**GOOD, "lane_markings": [0.0, 7.0, 3.5]}, "invalid_input", "lane_markings"),
    (
        "duplicate track ids",
        {**GOOD, "tracks": [{"track_id": "a", "x": 5.0, "y": 1.0}, {"track_id": "a", "x": 6.0, "y": 2.0}]},
        "invalid_input",
        "tracks[1].track_id",
    ),
]


@pytest.mark.parametrize(("message", "code", "field"), [c[1:] for c in BAD_MESSAGES], ids=[c[0] for c in BAD_MESSAGES])
def test_bad_messages_get_an_error_and_the_connection_stays(client, message, code, field):
    with client.websocket_connect("/v1/stream") as ws:
        error = send(ws, message)["error"]
        assert (error["code"], error["field"]) == (code, field), error
        assert send(ws, GOOD) == {"t": 1.0, "predictions": [], "warming_up": ["a"]}  # the bad frame left no trace


def test_binary_messages_are_read_as_json(client):
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_bytes(json.dumps(GOOD).encode())
        assert ws.receive_json()["warming_up"] == ["a"]


def test_too_many_tracks_refuses_only_the_new_ones(make_client):
    client = make_client(max_tracks_per_stream=2)
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_text(json.dumps(frame(0, "abc")))
        error = ws.receive_json()["error"]
        assert (error["code"], error["track_id"]) == ("too_many_tracks", "c")
        assert ws.receive_json()["warming_up"] == ["a", "b"]  # the frame's answer follows


def test_an_oversize_message_is_an_error_and_the_connection_stays(make_client):
    client = make_client(max_ws_message_bytes=300)
    with client.websocket_connect("/v1/stream") as ws:
        error = send(ws, frame(0, "abcdef"))["error"]
        assert error["code"] == "payload_too_large"
        assert send(ws, frame(1, "a"))["warming_up"] == ["a"]


def test_lane_markings_are_kept_once_sent(client, predictor):
    narrow = [0.0, 3.5, 7.0]  # a two-lane road: x = 9.5 m is off it, though on the model's road
    with client.websocket_connect("/v1/stream") as ws:
        for k in range(50):
            message = {"t": frame_time(k), "tracks": [{"track_id": "a", "x": 5.0, "y": 1.5 * k}]}
            if k == 0:
                message["lane_markings"] = narrow
            answer = send(ws, message)
        want = predictor.predict(np.full((1, 50), 5.0), 1.5 * np.arange(50)[None, :], np.array(narrow))
        got = answer["predictions"][0]
        assert got["intention"]["keep"] == pytest.approx(want.probabilities[0, 0], abs=1e-6)
        np.testing.assert_allclose(got["modes"][0]["x"], want.mode_x[0, want.best[0]], atol=ROUNDING_M)

        ws.send_text(json.dumps({"t": frame_time(50), "tracks": [{"track_id": "z", "x": 9.5, "y": 0.0}]}))
        error = ws.receive_json()["error"]
        assert (error["code"], error["track_id"], error["field"]) == ("invalid_input", "z", "tracks[0].x")
        assert ws.receive_json()["warming_up"] == []
