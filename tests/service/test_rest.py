"""POST /v1/predict and the other REST routes, in process (TestClient)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from app.core.contract import DT_S, HORIZON_STEPS, INTENTIONS
from app.render import ANSWER_DECIMALS
from app.schemas import PredictResponse

# Answers give positions to the millimetre; 1e-6 m more for float noise between batch compositions.
ROUNDING_M = 0.5 * 10.0**-ANSWER_DECIMALS + 1e-6

SENTINEL = 1234.5  # a value placed in a body and then replaced by raw JSON text JSON cannot carry


def body_of(*tracks: dict) -> dict:
    return {"tracks": list(tracks)}


def with_raw(body: dict, raw: str) -> bytes:
    """The body as JSON with the one SENTINEL number replaced by `raw` (NaN, 1e400, ...)."""
    text = json.dumps(body)
    assert text.count(str(SENTINEL)) == 1
    return text.replace(str(SENTINEL), raw).encode()


def test_positions_and_times_are_given_to_the_millimetre(client, make_history):
    r = client.post("/v1/predict", json=body_of({"track_id": "831", **make_history(lane=2, drift_mps=0.3)}))
    assert r.status_code == 200, r.text
    (p,) = r.json()["predictions"]
    assert p["trajectory"]["t"] == [round(DT_S * (k + 1), ANSWER_DECIMALS) for k in range(HORIZON_STEPS)]
    values = p["trajectory"]["x"] + p["trajectory"]["y"] + [v for m in p["modes"] for v in m["x"] + m["y"]]
    assert values == [round(v, ANSWER_DECIMALS) for v in values]
    # Probabilities are not rounded.
    assert any(v != round(v, ANSWER_DECIMALS) for v in p["intention"].values())


def test_predictions_come_in_request_order_with_the_documented_shape(client, make_history):
    tracks = [
        {"track_id": "831", **make_history(lane=1)},
        {"track_id": "7", **make_history(lane=3, drift_mps=0.4)},
        {"track_id": "abc", **make_history(lane=5, speed_mps=25.0)},
    ]
    r = client.post("/v1/predict", json=body_of(*tracks))
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/json"
    answer = r.json()
    PredictResponse.model_validate(answer)  # what is sent is what OpenAPI documents
    assert answer["model"] == {"name": "untrained", "version": "test"}
    assert [p["track_id"] for p in answer["predictions"]] == ["831", "7", "abc"]
    for p in answer["predictions"]:
        assert list(p["intention"]) == list(INTENTIONS)
        assert sum(p["intention"].values()) == pytest.approx(1.0, abs=1e-6)
        assert p["trajectory"]["t"] == pytest.approx([DT_S * (k + 1) for k in range(HORIZON_STEPS)])
        modes = p["modes"]
        assert sorted(m["intention"] for m in modes) == sorted(INTENTIONS)
        probabilities = [m["probability"] for m in modes]
        assert probabilities == sorted(probabilities, reverse=True)
        assert probabilities[0] == max(p["intention"].values())
        assert (p["trajectory"]["x"], p["trajectory"]["y"]) == (modes[0]["x"], modes[0]["y"])
        assert all(len(m["x"]) == len(m["y"]) == HORIZON_STEPS for m in modes)


def test_answers_equal_the_predictor_called_directly(client, predictor, make_history):
    road = [0.0, 3.5, 7.0, 10.5]
    tracks = [
        {"track_id": "a", **make_history(lane=0)},
        {"track_id": "b", **make_history(lane=2, drift_mps=-0.3), "lane_markings": road},
        {"track_id": "c", **make_history(lane=4)},
    ]
    answer = client.post("/v1/predict", json=body_of(*tracks)).json()["predictions"]
    for track, got in zip(tracks, answer, strict=True):
        markings = np.array(track["lane_markings"]) if "lane_markings" in track else None
        want = predictor.predict(np.array([track["x"]]), np.array([track["y"]]), markings)
        by_name = {m["intention"]: m for m in got["modes"]}
        for k, name in enumerate(INTENTIONS):
            # Batched with other tracks, the float32 networks differ only in their last bits.
            np.testing.assert_allclose(by_name[name]["x"], want.mode_x[0, k], rtol=0, atol=ROUNDING_M)
            np.testing.assert_allclose(by_name[name]["y"], want.mode_y[0, k], rtol=0, atol=ROUNDING_M)
            assert got["intention"][name] == pytest.approx(want.probabilities[0, k], abs=1e-6)


def test_concurrent_requests_each_get_their_own_answers(make_client, make_history):
    client = make_client(max_wait_ms=20.0)  # a long wait so the requests share batches
    bodies = [body_of({"track_id": f"t{i}", **make_history(lane=i % 6, y0=10.0 * i)}) for i in range(6)]
    alone = [client.post("/v1/predict", json=b).json()["predictions"] for b in bodies]
    together: list = [None] * len(bodies)

    def call(i: int) -> None:
        together[i] = client.post("/v1/predict", json=bodies[i]).json()["predictions"]

    threads = [threading.Thread(target=call, args=(i,)) for i in range(len(bodies))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(alone, together, strict=True):
        assert a[0]["track_id"] == b[0]["track_id"]
        # one rounding step: float noise between batch compositions may tip a value over a half mm
        np.testing.assert_allclose(a[0]["trajectory"]["y"], b[0]["trajectory"]["y"], atol=10.0**-ANSWER_DECIMALS + 1e-6)


def _set(path: tuple, value):
    def edit(body: dict) -> dict:
        target = body
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        return body

    return edit


def _raw(path: tuple, raw: str):
    return lambda body: with_raw(_set(path, SENTINEL)(body), raw)


def _extend_tracks(n: int):
    return lambda body: {"tracks": [{**body["tracks"][0], "track_id": str(i)} for i in range(n)]}


BAD_INPUTS = [
    # (case, edit of a good two-track body, expected status, field the answer must name)
    ("history one step short", _set(("tracks", 0, "x"), [5.0] * 49), 422, "tracks[0].x"),
    ("history one step long", _set(("tracks", 1, "y"), [5.0] * 51), 422, "tracks[1].y"),
    ("NaN literal", _raw(("tracks", 0, "x", 3), "NaN"), 422, "tracks[0].x[3]"),
    ("Infinity literal", _raw(("tracks", 1, "x", 0), "-Infinity"), 422, "tracks[1].x[0]"),
    ("1e400 overflows to inf", _raw(("tracks", 0, "y", 7), "1e400"), 422, "tracks[0].y[7]"),
    ("finite but absurd", _set(("tracks", 0, "y", 7), 1e300), 422, "tracks[0].y[7]"),
    ("number as a string", _set(("tracks", 1, "x", 2), "5.5"), 422, "tracks[1].x[2]"),
    ("boolean", _set(("tracks", 0, "y", 0), True), 422, "tracks[0].y[0]"),
    ("null", _set(("tracks", 0, "x", 9), None), 422, "tracks[0].x[9]"),
    ("history not a list", _set(("tracks", 0, "x"), "abc"), 422, "tracks[0].x"),
    ("unsorted lane markings", _set(("tracks", 1, "lane_markings"), [0.0, 7.3, 3.6]), 422, "tracks[1].lane_markings"),
    ("equal lane markings", _set(("tracks", 1, "lane_markings"), [0.0, 3.6, 3.6]), 422, "tracks[1].lane_markings"),
    ("one lane marking", _set(("tracks", 0, "lane_markings"), [3.6]), 422, "tracks[0].lane_markings"),
    ("track off the model's road", _set(("tracks", 1, "x"), [40.0] * 50), 422, "tracks[1].x"),
    ("track off its own road", _set(("tracks", 0, "lane_markings"), [10.0, 13.6]), 422, "tracks[0].x"),
    ("empty track list", _set(("tracks",), []), 422, "tracks"),
    ("no track list", lambda body: {}, 422, "tracks"),
    ("duplicate track ids", _set(("tracks", 1, "track_id"), "831"), 422, "tracks[1].track_id"),
    ("integer track id", _set(("tracks", 0, "track_id"), 831), 422, "tracks[0].track_id"),
    ("empty track id", _set(("tracks", 1, "track_id"), ""), 422, "tracks[1].track_id"),
    ("too many tracks", _extend_tracks(5), 422, "tracks"),
    ("unknown top-level field", _set(("model",), "x"), 422, "model"),
    ("unknown track field", _set(("tracks", 1, "speed"), 15.0), 422, "tracks[1].speed"),
    ("malformed JSON", lambda body: b'{"tracks": [', 422, None),
    ("not an object", lambda body: b"[1, 2]", 422, None),
]


@pytest.mark.parametrize(("edit", "status", "field"), [c[1:] for c in BAD_INPUTS], ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_refused_naming_the_field(make_client, make_history, edit, status, field):
    client = make_client(max_tracks_per_request=4)
    good = body_of(
        {"track_id": "831", **make_history(lane=1), "lane_markings": [0.0, 3.66, 7.32, 10.97]},
        {"track_id": "832", **make_history(lane=4), "lane_markings": [0.0, 3.66, 7.32, 10.97, 14.63, 18.29, 21.95]},
    )
    body = edit(good)
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    r = client.post("/v1/predict", content=content, headers={"content-type": "application/json"})
    assert r.status_code == status, r.text
    error = r.json()["error"]
    assert error["field"] == field, error
    assert error["message"]
    assert error["code"] in {"invalid_input", "invalid_json", "too_many_tracks"}


def test_off_road_error_names_the_track_id(client, make_history):
    tracks = [{"track_id": "ok", **make_history(lane=1)}, {"track_id": "lost", **make_history(lane=1)}]
    tracks[1]["x"][30] = -5.0
    error = client.post("/v1/predict", json=body_of(*tracks)).json()["error"]
    assert (error["field"], error["track_id"]) == ("tracks[1].x", "lost")
    assert "outside the road" in error["message"]


@pytest.mark.parametrize("chunked", [False, True], ids=["content-length", "chunked"])
def test_body_over_the_limit_is_413_before_parsing(make_client, make_history, chunked):
    client = make_client(max_body_bytes=1000)
    content = json.dumps(body_of(*({"track_id": str(i), **make_history()} for i in range(2)))).encode()
    assert len(content) > 1000
    # A generator makes the client send it chunked, without a Content-Length to check up front.
    sent = (content[i : i + 500] for i in range(0, len(content), 500)) if chunked else content
    r = client.post("/v1/predict", content=sent, headers={"content-type": "application/json"})
    assert r.status_code == 413, r.text
    assert r.json()["error"]["code"] == "payload_too_large"


class SlowPredictor:
    """The real predictor, held at a gate: keeps the one worker busy so that the queue fills."""

    def __init__(self, inner):
        self.inner = inner
        self.manifest, self.default_markings = inner.manifest, inner.default_markings
        self.name, self.version = inner.name, inner.version
        self.entered, self.gate = threading.Event(), threading.Event()

    def predict(self, x, y, markings=None, neighbours=None):
        self.entered.set()
        self.gate.wait(30.0)
        return self.inner.predict(x, y, markings, neighbours)


def test_full_queue_answers_503_with_retry_after_at_once(make_client, predictor, make_history, wait_until):
    slow = SlowPredictor(predictor)
    # inline_max_tracks=0: the first request must be held by the worker, not on the event loop.
    client = make_client(
        served=slow,
        workers=1,
        queue_limit_tracks=2,
        max_tracks_per_request=1,
        max_tracks_per_stream=1,
        inline_max_tracks=0,
    )
    batcher = client.app.state.runtime.batcher
    body = body_of({"track_id": "831", **make_history()})
    statuses: list[int] = []

    def call() -> None:
        statuses.append(client.post("/v1/predict", json=body).status_code)

    threads = [threading.Thread(target=call) for _ in range(3)]
    threads[0].start()
    wait_until(slow.entered.is_set)  # the worker holds the first track
    for t in threads[1:]:
        t.start()
    wait_until(lambda: batcher.queued_tracks == 2)  # the queue is full

    r = client.post("/v1/predict", json=body)
    slow.gate.set()
    for t in threads:
        t.join()
    assert r.status_code == 503, r.text
    assert r.headers["retry-after"] == "1"
    assert r.json()["error"]["code"] == "overloaded"
    assert statuses == [200, 200, 200]  # the queued ones were answered once the worker was free
    assert batcher.queued_tracks == 0


class FailingPredictor(SlowPredictor):
    """Raises for tracks whose last y is 666 m: a stand-in for a bug inside inference."""

    def predict(self, x, y, markings=None, neighbours=None):
        if (y[:, -1] == 666.0).any():
            raise RuntimeError("inference bug")
        return self.inner.predict(x, y, markings, neighbours)


def test_an_inference_failure_is_a_500_and_the_service_goes_on(make_client, predictor, make_history):
    from fastapi.testclient import TestClient

    served = make_client(served=FailingPredictor(predictor)).app
    client = TestClient(served, raise_server_exceptions=False)  # answer as a real server would
    bad = {"track_id": "x", **make_history()}
    bad["y"][-1] = 666.0
    r = client.post("/v1/predict", json=body_of(bad))
    assert r.status_code == 500
    assert r.json()["error"]["code"] == "internal"
    assert client.post("/v1/predict", json=body_of({"track_id": "ok", **make_history()})).status_code == 200
