"""World coordinates end to end: a real `trajpred serve` process, real HTTP and WebSocket clients,
a road on a curve."""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
from websockets.sync.client import connect
from world_scene import LANE_M, MODEL_MARKINGS, arc_line, arc_world

from app.core.contract import DT_S, HISTORY_STEPS
from app.render import ANSWER_DECIMALS
from benchmarks.server import ServerProcess, free_port, service_command

pytestmark = pytest.mark.slow

RADIUS_M = 800.0
ROAD = {"reference_line": arc_line(RADIUS_M, 600.0, 3.0), "lane_markings": MODEL_MARKINGS}


@pytest.fixture(scope="module")
def server(untrained_model_dir, tmp_path_factory) -> Iterator[ServerProcess]:
    port = free_port()
    log = tmp_path_factory.mktemp("world_e2e") / "serve.log"
    process = ServerProcess("trajpred serve", service_command(untrained_model_dir, port), port, log)
    process.start()
    process.wait_ready()
    yield process
    process.stop()


VEHICLES = {"a": (2, 18.0, 50.0), "b": (5, 26.0, 120.0)}  # lane, speed m/s, s at frame 0


def positions(tid: str, frames: range) -> tuple[list[float], list[float]]:
    """World x, y of lane keeper `tid` at these frames."""
    lane, speed, s0 = VEHICLES[tid]
    s = s0 + speed * DT_S * np.array(frames)
    x, y = arc_world(s, np.full(s.shape, (lane + 0.5) * LANE_M + 0.4), RADIUS_M)
    return x.round(4).tolist(), y.round(4).tolist()


def test_rest_and_stream_in_world_coordinates_agree_over_real_connections(server):
    k_last = HISTORY_STEPS + 4
    ws_url = server.url.replace("http://", "ws://") + "/v1/stream"
    with connect(ws_url) as ws:
        for k in range(k_last + 1):
            tracks = []
            for tid in VEHICLES:
                (x,), (y,) = positions(tid, range(k, k + 1))
                tracks.append({"track_id": tid, "x": x, "y": y})
            message = {"t": round(DT_S * k, 6), "tracks": tracks, **({"road": ROAD} if k == 0 else {})}
            ws.send(json.dumps(message))
            answer = json.loads(ws.recv(timeout=10))
            assert "error" not in answer, answer
        assert [p["track_id"] for p in answer["predictions"]] == ["a", "b"]
        ws.send(json.dumps({"t": 99.0, "tracks": [], "road": {"reference_line": ROAD["reference_line"][:10]}}))
        assert json.loads(ws.recv(timeout=10))["error"]["field"] == "road"  # another road: refused
    window = range(k_last - HISTORY_STEPS + 1, k_last + 1)
    tracks = [dict(zip(("x", "y"), positions(tid, window), strict=True), track_id=tid) for tid in VEHICLES]
    r = httpx.post(server.url + "/v1/predict", json={"tracks": tracks, "road": ROAD}, timeout=10)
    assert r.status_code == 200, r.text
    for streamed, posted in zip(answer["predictions"], r.json()["predictions"], strict=True):
        assert streamed["track_id"] == posted["track_id"]
        for key in ("x", "y"):
            np.testing.assert_allclose(
                streamed["trajectory"][key], posted["trajectory"][key], atol=10.0**-ANSWER_DECIMALS + 1e-6
            )


def test_a_road_refusal_over_http_names_the_field(server):
    tracks = [
        dict(zip(("x", "y"), positions(tid, range(HISTORY_STEPS)), strict=True), track_id=tid) for tid in VEHICLES
    ]
    road = {"reference_line": ROAD["reference_line"][:20]}  # 57 m: a's history runs to 138 m
    r = httpx.post(server.url + "/v1/predict", json={"tracks": tracks, "road": road}, timeout=10)
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    assert error["field"] == "road.reference_line" and error["track_id"] in {"a", "b"}
    assert "past the reference line's last point" in error["message"]
