"""End to end: a real `trajpred serve` process on a free loopback port, real HTTP and WebSocket clients."""

from __future__ import annotations

import json
import signal
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect

from app.core.contract import INTENTIONS
from app.render import ANSWER_DECIMALS
from tests.service.real_server import Server, serving

pytestmark = pytest.mark.slow

# REST answer vs the offline PyTorch model, m: float32 differences plus the answer's rounding
PARITY_M = 1e-4 + 0.5 * 10.0**-ANSWER_DECIMALS


@pytest.fixture(scope="module")
def server(untrained_model_dir, tmp_path_factory) -> Iterator[Server]:
    with serving(untrained_model_dir, tmp_path_factory.mktemp("e2e") / "serve.log") as s:
        yield s


def track(track_id: str, lane: int, speed: float, drift: float) -> dict:
    k = np.arange(50)
    x = (lane + 0.35) * 3.6576 + drift * 0.1 * k
    y = 80.0 + speed * 0.1 * k + 0.02 * (0.1 * k) ** 2
    return {"track_id": track_id, "x": x.tolist(), "y": y.tolist()}


def test_healthy_and_ready(server):
    assert httpx.get(server.url + "/healthz").json() == {"status": "alive"}
    assert httpx.get(server.url + "/readyz").json()["model"] == {"name": "untrained", "version": "test"}


def test_rest_answer_equals_the_offline_pytorch_model(server, untrained_model):
    import torch

    from app.predictor import PredictionPipeline

    _, intention_net, trajectory_net = untrained_model

    def torch_fn(net):
        def run(features: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return net(torch.from_numpy(features)).numpy()

        return run

    markings = json.loads(httpx.get(server.url + "/v1/model").text)["road"]["markings"]
    offline = PredictionPipeline(torch_fn(intention_net), torch_fn(trajectory_net), np.array(markings))
    tracks = [track("a", 1, 14.0, 0.0), track("b", 3, 22.0, 0.6), track("c", 5, 9.0, -0.4)]
    r = httpx.post(server.url + "/v1/predict", json={"tracks": tracks})
    assert r.status_code == 200, r.text
    want = offline.predict(np.array([t["x"] for t in tracks]), np.array([t["y"] for t in tracks]))
    for i, got in enumerate(r.json()["predictions"]):
        assert got["track_id"] == tracks[i]["track_id"]
        by_name = {m["intention"]: m for m in got["modes"]}
        for k, name in enumerate(INTENTIONS):
            assert got["intention"][name] == pytest.approx(want.probabilities[i, k], abs=1e-4)
            np.testing.assert_allclose(by_name[name]["x"], want.mode_x[i, k], rtol=0, atol=PARITY_M)
            np.testing.assert_allclose(by_name[name]["y"], want.mode_y[i, k], rtol=0, atol=PARITY_M)
        best = int(want.best[i])
        np.testing.assert_allclose(got["trajectory"]["y"], want.mode_y[i, best], rtol=0, atol=PARITY_M)


def test_stream_over_a_real_websocket_matches_rest(server):
    tracks = [track("a", 1, 14.0, 0.0), track("b", 4, 20.0, 0.3)]
    ws_url = server.url.replace("http://", "ws://") + "/v1/stream"
    with connect(ws_url) as ws:
        for k in range(50):  # the REST tracks, one frame per step
            message = {
                "t": round(3.0 + 0.1 * k, 6),
                "tracks": [{"track_id": t["track_id"], "x": t["x"][k], "y": t["y"][k]} for t in tracks],
            }
            ws.send(json.dumps(message))
            answer = json.loads(ws.recv(timeout=10))
            if k < 49:
                assert answer["predictions"] == [] and answer["warming_up"] == ["a", "b"]
        assert [p["track_id"] for p in answer["predictions"]] == ["a", "b"]
        ws.send("{not json")
        assert json.loads(ws.recv(timeout=10))["error"]["code"] == "invalid_json"
        ws.send(json.dumps({"t": 1.0, "tracks": []}))  # earlier than the last frame
        assert json.loads(ws.recv(timeout=10))["error"]["code"] == "out_of_order"
    rest = httpx.post(server.url + "/v1/predict", json={"tracks": tracks}).json()["predictions"]
    for streamed, posted in zip(answer["predictions"], rest, strict=True):
        # within one millimetre step: float noise may tip a rounded value either way
        np.testing.assert_allclose(
            streamed["trajectory"]["y"], posted["trajectory"]["y"], atol=10.0**-ANSWER_DECIMALS + 1e-6
        )


def test_metrics_report_what_happened(server):
    httpx.post(server.url + "/v1/predict", json={"tracks": [track("m", 2, 10.0, 0.0)]})
    r = httpx.get(server.url + "/metrics")
    assert r.headers["content-type"].startswith("text/plain")
    text = r.text
    assert 'trajpred_http_requests_total{method="POST",route="/v1/predict",status="200"}' in text
    assert 'trajpred_stream_messages_total{outcome="ok"}' in text
    assert 'trajpred_stream_messages_total{outcome="invalid_json"} 1.0' in text
    assert 'trajpred_stage_duration_seconds_bucket{le="+Inf",stage="inference"}' in text
    assert "trajpred_batch_tracks_bucket" in text and "process_cpu_seconds_total" in text
    assert "trajpred_open_streams 0.0" in text


def test_sigterm_exits_cleanly_with_a_stream_open(untrained_model_dir, tmp_path):
    s = Server(untrained_model_dir, tmp_path / "serve.log")
    try:
        s.wait_ready()
        with connect(s.url.replace("http://", "ws://") + "/v1/stream") as ws:
            ws.send(json.dumps({"t": 0.0, "tracks": [{"track_id": "a", "x": 5.0, "y": 0.0}]}))
            assert json.loads(ws.recv(timeout=10))["warming_up"] == ["a"]
            started = time.monotonic()
            s.process.send_signal(signal.SIGTERM)
            assert s.process.wait(20) == 0, s.output()
            assert time.monotonic() - started < 15
    finally:
        code = s.stop()
    log = s.output()
    assert code == 0
    assert "Application shutdown complete" in log and "Traceback" not in log, log
