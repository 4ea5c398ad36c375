"""Stream frames first: compact answers, skipped frames (superseded, past their deadline), and a
stream beside REST clients on a real two-process server."""

from __future__ import annotations

import asyncio
import json
import threading

import httpx
import pytest

from app.core.contract import HISTORY_STEPS
from app.schemas import CompactStreamAnswer, ErrorResponse, StreamAnswer
from tests.service.real_server import serving
from tests.service.test_stream import frame, send


def warm(ws, tracks: str) -> None:
    """Sends the frames before the first one predicted."""
    for k in range(HISTORY_STEPS - 1):
        send(ws, frame(k, tracks))


def test_a_compact_answer_holds_the_full_answers_content_once(make_client):
    client = make_client()
    answers = {}
    for compact in (False, True):
        with client.websocket_connect("/v1/stream" + ("?compact=true" if compact else "")) as ws:
            warm(ws, "abc")
            answers[compact] = send(ws, frame(HISTORY_STEPS - 1, "abc"))
    full = StreamAnswer.model_validate(answers[False]).model_dump(exclude_none=True)
    small = CompactStreamAnswer.model_validate(answers[True]).model_dump(exclude_none=True)
    assert "trajectory" not in json.dumps(answers[True])
    assert small["t"] == full["t"] and small["warming_up"] == full["warming_up"]
    for got, want in zip(small["predictions"], full["predictions"], strict=True):
        assert got["modes"] == want["modes"] and got["intention"] == want["intention"]
        assert small["horizon_t"] == want["trajectory"]["t"]
        assert (got["modes"][0]["x"], got["modes"][0]["y"]) == (want["trajectory"]["x"], want["trajectory"]["y"])
    assert len(json.dumps(answers[True])) < 0.8 * len(json.dumps(answers[False]))


def test_a_bad_compact_flag_is_named_and_the_connection_closed(client):
    from starlette.websockets import WebSocketDisconnect

    with client.websocket_connect("/v1/stream?compact=maybe") as ws:
        error = ErrorResponse.model_validate(ws.receive_json()).error
        assert error.field == "compact" and "true or false" in error.message
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
        assert closed.value.code == 1008


def test_a_frame_past_its_deadline_is_skipped_and_still_counts_as_history(make_client):
    client = make_client(stream_deadline_ms=1e-6)  # no inference can finish this soon
    with client.websocket_connect("/v1/stream") as ws:
        warm(ws, "ab")
        answer = send(ws, frame(HISTORY_STEPS - 1, "ab"))
        error = ErrorResponse.model_validate(answer).error
        assert (error.code, error.field, error.t, error.reason) == (
            "frame_skipped",
            "t",
            frame(HISTORY_STEPS - 1, "")["t"],
            "deadline",
        )
        assert "stream_deadline_ms" in error.message
    metrics = client.get("/metrics").text
    assert 'trajpred_stream_messages_total{outcome="frame_skipped"} 1.0' in metrics


def test_frames_sent_faster_than_served_are_answered_in_order_the_newest_predicted(make_client):
    client = make_client()
    burst = 12
    with client.websocket_connect("/v1/stream") as ws:
        warm(ws, "abcdef")
        for k in range(HISTORY_STEPS - 1, HISTORY_STEPS - 1 + burst):  # all sent before any is read
            ws.send_text(json.dumps(frame(k, "abcdef")))
        answers = [ws.receive_json() for _ in range(burst)]
        # The frames skipped went into the histories: the next frame is predicted from all of them.
        after = send(ws, frame(HISTORY_STEPS - 1 + burst, "abcdef"))
    times = [a["t"] if "t" in a else a["error"]["t"] for a in answers]
    assert times == [frame(k, "")["t"] for k in range(HISTORY_STEPS - 1, HISTORY_STEPS - 1 + burst)]
    skipped = [a["error"] for a in answers if "error" in a]
    assert skipped, "a burst of 12 frames was predicted frame by frame: nothing read ahead"
    assert all(e["code"] == "frame_skipped" and e["reason"] == "superseded" for e in skipped)
    assert "predictions" in answers[-1] and len(answers[-1]["predictions"]) == 6  # the newest is predicted
    assert [p["history_steps"] for p in after["predictions"]] == [HISTORY_STEPS] * 6


@pytest.mark.slow
def test_a_stream_beside_rest_clients_on_two_processes_loses_nothing(untrained_model_dir, tmp_path):
    """Every frame gets exactly one answer, in order (predictions or frame_skipped), and every REST
    request a 200 or a 503 with Retry-After, while both share a two-process server."""
    from websockets.asyncio.client import connect

    from tests.service.test_stream_abuse import _frame

    body = json.dumps({"tracks": [{"track_id": "r", "x": [5.0] * 50, "y": [1.5 * k for k in range(50)]}]})
    statuses: list[tuple[int, str | None]] = []
    stop = threading.Event()

    def rest_client(url: str) -> None:
        with httpx.Client(base_url=url, timeout=10.0) as http:
            while not stop.is_set():
                r = http.post("/v1/predict", content=body, headers={"content-type": "application/json"})
                statuses.append((r.status_code, r.headers.get("retry-after")))

    async def stream(url: str) -> list[dict]:
        answers = []
        async with connect(url.replace("http://", "ws://") + "/v1/stream?compact=true", max_size=None) as ws:
            for k in range(HISTORY_STEPS + 30):
                await ws.send(json.dumps(_frame(0.1 * k, 100)))
                answers.append(json.loads(await ws.recv()))
                await asyncio.sleep(0.02)
        return answers

    with serving(untrained_model_dir, tmp_path / "serve.log", processes=2) as server:
        clients = [threading.Thread(target=rest_client, args=(server.url,)) for _ in range(4)]
        for c in clients:
            c.start()
        try:
            answers = asyncio.run(stream(server.url))
        finally:
            stop.set()
            for c in clients:
                c.join(15.0)
    times = [a["t"] if "t" in a else a["error"]["t"] for a in answers]
    assert times == [round(0.1 * k, 6) for k in range(HISTORY_STEPS + 30)]
    for a in answers[HISTORY_STEPS - 1 :]:
        if "error" in a:
            assert a["error"]["code"] == "frame_skipped", a
        else:
            CompactStreamAnswer.model_validate(a)
            assert len(a["predictions"]) == 100
    assert statuses and all(s == 200 or (s == 503 and retry) for s, retry in statuses), set(statuses)


def test_with_every_frame_a_burst_is_predicted_frame_by_frame(make_client):
    client = make_client(stream_deadline_ms=1e-6)  # not even the deadline skips them
    with client.websocket_connect("/v1/stream?every_frame=true") as ws:
        warm(ws, "abc")
        for k in range(HISTORY_STEPS - 1, HISTORY_STEPS + 7):
            ws.send_text(json.dumps(frame(k, "abc")))
        answers = [ws.receive_json() for _ in range(8)]
    assert all(len(StreamAnswer.model_validate(a).predictions) == 3 for a in answers)
