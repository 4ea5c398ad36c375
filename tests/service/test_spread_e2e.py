"""Spreads end to end: a real `trajpred serve` on a model that predicts them, real HTTP and
WebSocket clients; and a model without them, whose answers leave the fields out."""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
import torch
from websockets.sync.client import connect

from app.core.contract import HORIZON_STEPS, INTENTIONS
from app.predictor import PredictionPipeline
from app.render import ANSWER_DECIMALS
from benchmarks import load
from tests.service.test_e2e import PARITY_M, Server, track
from training.models import WithSpreads

pytestmark = pytest.mark.slow

SPREAD_KEYS = ("sigma_x", "sigma_y")


@pytest.fixture(scope="module")
def spread_server(untrained_spread_model, tmp_path_factory) -> Iterator[Server]:
    s = Server(untrained_spread_model[0], tmp_path_factory.mktemp("spread") / "serve.log")
    s.wait_ready()
    yield s
    s.stop()


def _torch_pipeline(intention_net, trajectory_net, markings) -> PredictionPipeline:
    graph = WithSpreads(trajectory_net)

    def intention(features: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return intention_net(torch.from_numpy(features)).numpy()

    def trajectory(features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            outputs, spreads = graph(torch.from_numpy(features))
        return outputs.numpy(), spreads.numpy()

    return PredictionPipeline(intention, trajectory, np.asarray(markings))


def test_model_endpoint_describes_the_spreads(spread_server):
    manifest = httpx.get(spread_server.url + "/v1/model").json()
    assert manifest["spread"]["output"] == "spreads"
    assert manifest["spread"]["columns"] == ["sigma_y", "sigma_x"]
    assert manifest["spread"]["unit"] == "m"


def test_rest_spreads_equal_the_offline_pytorch_model(spread_server, untrained_spread_model):
    _, intention_net, trajectory_net = untrained_spread_model
    markings = httpx.get(spread_server.url + "/v1/model").json()["road"]["markings"]
    offline = _torch_pipeline(intention_net, trajectory_net, markings)
    tracks = [track("a", 1, 14.0, 0.0), track("b", 3, 22.0, 0.6), track("c", 6, 9.0, 0.0)]
    r = httpx.post(spread_server.url + "/v1/predict", json={"tracks": tracks})
    assert r.status_code == 200, r.text
    want = offline.predict(np.array([t["x"] for t in tracks]), np.array([t["y"] for t in tracks]))
    assert want.sigma_x is not None and want.sigma_y is not None
    for i, got in enumerate(r.json()["predictions"]):
        by_name = {m["intention"]: m for m in got["modes"]}
        for k, name in enumerate(INTENTIONS):
            mode = by_name[name]
            assert "rho_xy" not in mode  # road-aligned: x and y independent
            np.testing.assert_allclose(mode["sigma_x"], want.sigma_x[i, k], rtol=0, atol=PARITY_M)
            np.testing.assert_allclose(mode["sigma_y"], want.sigma_y[i, k], rtol=0, atol=PARITY_M)
            assert min(mode["sigma_x"] + mode["sigma_y"]) > 0
        # The trajectory is the most probable mode, modes[0], which carries its spreads.
        assert got["modes"][0]["intention"] == INTENTIONS[int(want.best[i])] and "sigma_x" not in got["trajectory"]
        # A track in an edge lane has no lane beyond it: that change's mode is keep's, spreads too.
        if tracks[i]["track_id"] == "c":
            assert by_name["right"]["sigma_x"] == by_name["keep"]["sigma_x"]


def test_stream_answers_carry_the_spreads(spread_server):
    tracks = [track("a", 2, 14.0, 0.0)]
    with connect(spread_server.url.replace("http://", "ws://") + "/v1/stream") as ws:
        for k in range(50):
            frame = {
                "t": round(0.1 * k, 6),
                "tracks": [{"track_id": "a", "x": tracks[0]["x"][k], "y": tracks[0]["y"][k]}],
            }
            ws.send(json.dumps(frame))
            answer = json.loads(ws.recv(timeout=10))
    rest = httpx.post(spread_server.url + "/v1/predict", json={"tracks": tracks}).json()["predictions"][0]
    streamed = answer["predictions"][0]
    for key in SPREAD_KEYS:
        assert len(streamed["modes"][0][key]) == HORIZON_STEPS
        np.testing.assert_allclose(streamed["modes"][0][key], rest["modes"][0][key], atol=10.0**-ANSWER_DECIMALS + 1e-6)


def test_world_answers_turn_the_spreads_with_the_road(spread_server):
    """On a straight road at 30 degrees, the world covariance is the road one turned by 30 degrees:
    sigma_x^2 = c^2 s_along^2 + s^2 s_across^2, and so on (the frame is exact on a straight line)."""
    angle = np.radians(30.0)
    # d is to the right of the direction of travel (app/core/reference_line.py)
    along, across = np.array([np.cos(angle), np.sin(angle)]), np.array([np.sin(angle), -np.cos(angle)])
    markings = [round(3.6576 * k, 4) for k in range(8)]
    origin = np.array([500.0, -200.0])

    def world(s, d):
        points = origin + np.multiply.outer(np.asarray(s), along) + np.multiply.outer(np.asarray(d), across)
        return points[..., 0], points[..., 1]

    road_tracks = [track("a", 2, 14.0, 0.0), track("b", 4, 20.0, 0.3)]
    line_x, line_y = world(np.linspace(-50.0, 600.0, 14), 0.0)
    road = {"reference_line": np.c_[line_x, line_y].tolist(), "lane_markings": markings}
    world_tracks = []
    for t in road_tracks:
        x, y = world(t["y"], t["x"])
        world_tracks.append({"track_id": t["track_id"], "x": x.tolist(), "y": y.tolist()})
    aligned = httpx.post(spread_server.url + "/v1/predict", json={"tracks": road_tracks}).json()["predictions"]
    r = httpx.post(spread_server.url + "/v1/predict", json={"tracks": world_tracks, "road": road})
    assert r.status_code == 200, r.text
    for a, w in zip(aligned, r.json()["predictions"], strict=True):
        modes = {m["intention"]: m for m in a["modes"]}
        for got in w["modes"]:
            s_along, s_across = (
                np.array(modes[got["intention"]]["sigma_y"]),
                np.array(modes[got["intention"]]["sigma_x"]),
            )
            var_x = (along[0] * s_along) ** 2 + (across[0] * s_across) ** 2
            var_y = (along[1] * s_along) ** 2 + (across[1] * s_across) ** 2
            cov = along[0] * along[1] * s_along**2 + across[0] * across[1] * s_across**2
            np.testing.assert_allclose(got["sigma_x"], np.sqrt(var_x), atol=2e-3)
            np.testing.assert_allclose(got["sigma_y"], np.sqrt(var_y), atol=2e-3)
            np.testing.assert_allclose(got["rho_xy"], cov / np.sqrt(var_x * var_y), atol=3e-3)


def test_world_spreads_on_a_curve_stay_positive_and_bounded(spread_server):
    """On the bench's 750 m arc: finite, positive, and a correlation within [-1, 1]."""
    markings = [round(3.6576 * k, 4) for k in range(8)]
    body = load.world_body([track("a", 2, 14.0, 0.0), track("b", 5, 25.0, -0.3)], markings)
    r = httpx.post(spread_server.url + "/v1/predict", json=body)
    assert r.status_code == 200, r.text
    for prediction in r.json()["predictions"]:
        for mode in prediction["modes"]:
            assert min(mode["sigma_x"] + mode["sigma_y"]) > 0
            assert max(abs(v) for v in mode["rho_xy"]) <= 1.0


def test_a_model_without_spreads_leaves_the_fields_out(client, make_history):
    r = client.post("/v1/predict", json={"tracks": [{"track_id": "a", **make_history(lane=2)}]})
    assert r.status_code == 200, r.text
    prediction = r.json()["predictions"][0]
    for part in [prediction["trajectory"], *prediction["modes"]]:
        assert not set(part) & {"sigma_x", "sigma_y", "rho_xy"}
    assert "spread" not in client.get("/v1/model").json()


def test_openapi_documents_the_spreads(client):
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    assert {"sigma_x", "sigma_y", "rho_xy"} <= set(schema["Mode"]["properties"])
    assert "mixture" in schema["Mode"]["properties"]["sigma_x"]["description"]
    assert "modes[0]" in schema["Trajectory"]["description"]
    assert "spread" in schema["Manifest"]["properties"]
