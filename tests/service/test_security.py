"""Access control and what answers reveal: the optional API key, CORS, no internals in any body."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.security import WS_CLOSE_POLICY_VIOLATION, redact_paths
from app.service import create_app
from app.settings import Settings

KEY = "s3cret-key-\u00e9"  # non-ASCII on purpose: compared as bytes, never as str


@pytest.fixture
def keyed(make_client) -> TestClient:
    return make_client(api_key=KEY)


def _one_track(make_history) -> dict:
    return {"tracks": [{"track_id": "a", **make_history()}]}


# The API key -----------------------------------------------------------------------------------

GOOD_HEADERS = [{"X-API-Key": KEY}, {"Authorization": f"Bearer {KEY}"}, {"authorization": f"bearer  {KEY}"}]
BAD_HEADERS = [
    {},
    {"X-API-Key": "wrong"},
    {"X-API-Key": KEY[:-1]},  # a prefix of the key is not the key
    {"Authorization": f"Basic {KEY}"},
    {"Authorization": "Bearer"},
    {"X-API-Key": ""},
]


def _encoded(headers: dict[str, str]) -> dict[str, bytes]:
    # httpx sends str header values as ASCII; the key's UTF-8 bytes go through as bytes.
    return {k: v.encode("utf-8") for k, v in headers.items()}


@pytest.mark.parametrize("headers", GOOD_HEADERS)
def test_the_right_key_in_a_header_opens_every_v1_route(keyed, make_history, headers):
    h = _encoded(headers)
    assert keyed.get("/v1/model", headers=h).status_code == 200
    r = keyed.post("/v1/predict", json=_one_track(make_history), headers=h)
    assert r.status_code == 200, r.text


@pytest.mark.parametrize("headers", BAD_HEADERS)
@pytest.mark.parametrize(("method", "path"), [("GET", "/v1/model"), ("POST", "/v1/predict"), ("GET", "/v1/nothing")])
def test_a_missing_or_wrong_key_is_a_401_in_the_error_envelope(keyed, make_history, headers, method, path):
    r = keyed.request(method, path, json=_one_track(make_history), headers=_encoded(headers))
    assert r.status_code == 401, r.text
    assert r.headers["www-authenticate"] == "Bearer"
    error = r.json()["error"]
    assert error["code"] == "unauthorized" and "X-API-Key" in error["message"]
    assert KEY not in r.text


def test_the_query_parameter_is_for_websockets_only(keyed, make_history):
    r = keyed.post("/v1/predict", params={"api_key": KEY}, json=_one_track(make_history))
    assert r.status_code == 401


@pytest.mark.parametrize("path", ["/healthz", "/readyz", "/metrics", "/openapi.json"])
def test_probes_metrics_and_docs_stay_open(keyed, path):
    assert keyed.get(path).status_code == 200


def test_refusals_are_counted_on_metrics(keyed):
    keyed.get("/v1/model")
    assert 'route="unmatched",status="401"' in keyed.get("/metrics").text


def test_without_a_key_configured_v1_is_open(client, make_history):
    assert client.post("/v1/predict", json=_one_track(make_history)).status_code == 200


@pytest.mark.parametrize(
    ("url", "headers"),
    [
        ("/v1/stream", {"X-API-Key": KEY}),
        ("/v1/stream", {"Authorization": f"Bearer {KEY}"}),
        ("/v1/stream?api_key=s3cret-key-%C3%A9", {}),  # what a browser can do
    ],
)
def test_the_stream_takes_the_key_from_a_header_or_the_query(keyed, url, headers):
    with keyed.websocket_connect(url, headers=_encoded(headers)) as ws:
        ws.send_json({"t": 0.0, "tracks": [{"track_id": "a", "x": 5.0, "y": 0.0}]})
        assert ws.receive_json()["warming_up"] == ["a"]


@pytest.mark.parametrize("url", ["/v1/stream", "/v1/stream?api_key=wrong", "/v1/stream?api_key="])
def test_the_stream_without_the_key_gets_one_error_and_is_closed(keyed, url):
    with keyed.websocket_connect(url) as ws:
        error = ws.receive_json()["error"]
        assert error["code"] == "unauthorized"
        with pytest.raises(WebSocketDisconnect) as closed:
            ws.receive_json()
    assert closed.value.code == WS_CLOSE_POLICY_VIOLATION


def test_the_key_comes_from_the_environment_and_never_shows(monkeypatch):
    monkeypatch.setenv("TRAJPRED_API_KEY", KEY)
    s = Settings()
    assert s.api_key is not None and s.api_key.get_secret_value() == KEY
    assert KEY not in repr(s) and KEY not in str(s.model_dump())
    monkeypatch.setenv("TRAJPRED_API_KEY", "")
    assert Settings().api_key is None  # set but empty: no check that "" would pass


# CORS ------------------------------------------------------------------------------------------

ORIGIN = "https://viewer.example"
PREFLIGHT = {"Origin": ORIGIN, "Access-Control-Request-Method": "POST", "Access-Control-Request-Headers": "x-api-key"}


def test_cors_is_off_by_default(client):
    r = client.get("/healthz", headers={"Origin": ORIGIN})
    assert "access-control-allow-origin" not in r.headers
    assert client.options("/v1/predict", headers=PREFLIGHT).status_code == 405


def test_configured_origins_get_cors_and_preflight_needs_no_key(make_client, make_history):
    c = make_client(cors_origins=[ORIGIN], api_key=KEY)
    preflight = c.options("/v1/predict", headers=PREFLIGHT)
    assert preflight.status_code == 200
    assert preflight.headers["access-control-allow-origin"] == ORIGIN
    r = c.post("/v1/predict", json=_one_track(make_history), headers=_encoded({"Origin": ORIGIN, "X-API-Key": KEY}))
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == ORIGIN
    other = c.get("/healthz", headers={"Origin": "https://evil.example"})
    assert "access-control-allow-origin" not in other.headers


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("https://a.example,https://b.example", ["https://a.example", "https://b.example"]),
        ('["https://a"]', ["https://a"]),
    ],
)
def test_cors_origins_from_the_environment(monkeypatch, value, expected):
    monkeypatch.setenv("TRAJPRED_CORS_ORIGINS", value)
    assert Settings().cors_origins == expected


# Nothing internal in any answer ----------------------------------------------------------------

INTERNAL_PATH = "/srv/trajpred/app/secret_module.py"


class RaisingPredictor:
    """The real predictor's manifest and road, but predict fails like a bug deep inside would."""

    def __init__(self, real):
        self.manifest, self.default_markings = real.manifest, real.default_markings
        self.name, self.version = real.name, real.version

    def predict(self, x: np.ndarray, y: np.ndarray, markings: np.ndarray | None = None, neighbours=None):
        raise RuntimeError(f'Traceback (most recent call last):\n  File "{INTERNAL_PATH}", line 1')


@pytest.fixture
def raising_client(predictor) -> Iterator[TestClient]:
    # raise_server_exceptions=False: look at what a client would see, not at the re-raised bug.
    app = create_app(Settings(max_body_bytes=64 * 1024), RaisingPredictor(predictor))
    with TestClient(app, raise_server_exceptions=False) as c:
        yield c


LEAKS = ("Traceback", 'File "', ".py", "/srv/", "/tmp/", "/work/", "site-packages", ", line ")


def _assert_no_internals(text: str) -> None:
    for leak in LEAKS:
        assert leak not in text, f"{leak!r} in {text!r}"


@pytest.mark.parametrize(
    ("method", "path", "body", "status"),
    [
        ("GET", "/v2/nothing", None, 404),
        ("GET", "/v1/predict", None, 405),
        ("POST", "/v1/predict", b'{"tracks": [{"track_id": "a", "x": [1e999]}]}', 422),
        ("POST", "/v1/predict", b"{not json", 422),
        ("POST", "/v1/predict", b" " * (64 * 1024 + 1), 413),
        ("POST", "/v1/predict", "good", 500),
    ],
)
def test_no_answer_carries_a_stack_trace_or_a_path(raising_client, make_history, caplog, method, path, body, status):
    if body == "good":
        body = json.dumps(_one_track(make_history)).encode()
    with caplog.at_level(logging.ERROR):
        r = raising_client.request(method, path, content=body, headers={"content-type": "application/json"})
    assert r.status_code == status, r.text
    assert r.json()["error"]["code"]
    _assert_no_internals(r.text)
    if status == 500:
        assert r.json()["error"]["message"] == "internal error"
        assert INTERNAL_PATH in caplog.text  # the operator still gets the whole story


def test_a_failing_stream_frame_reveals_nothing(raising_client):
    with raising_client.websocket_connect("/v1/stream") as ws:
        for k in range(50):  # the 50th frame completes the window and reaches the predictor
            ws.send_json({"t": 0.1 * k, "tracks": [{"track_id": "a", "x": 5.0, "y": 1.5 * k}]})
            text = ws.receive_text()
        assert '"internal"' in text
        _assert_no_internals(text)


def test_an_unready_reason_names_no_server_path(tmp_path, wait_until, caplog):
    missing = tmp_path / "store" / "dual_lstm" / "7"
    with caplog.at_level(logging.ERROR, logger="trajpred.service"):
        with TestClient(create_app(Settings(model_dir=missing))) as c:
            wait_until(lambda: c.get("/readyz").json()["reason"] != "loading model")
            reason = c.get("/readyz").json()["reason"]
            predict = c.post("/v1/predict", json={"tracks": []})
    assert "cannot load model" in reason and str(tmp_path) not in reason
    assert predict.status_code == 503 and str(tmp_path) not in predict.text
    assert str(missing) in caplog.text  # the log keeps the full path


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "cannot load model from /srv/m/x/1: NoSuchFile: Load model from /srv/m/x/1/intention.onnx failed",
            "cannot load model from 1: NoSuchFile: Load model from intention.onnx failed",
        ),
        ("model dual/1 breaks the contract: contract.history_steps is 30", None),  # relative: kept
        ("model store /model_store does not exist", None),  # one component says nothing of the layout
    ],
)
def test_redact_paths(text, expected):
    assert redact_paths(text) == (text if expected is None else expected)
