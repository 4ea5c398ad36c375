"""Scenes end to end: a real `trajpred serve` on a model with surroundings, real HTTP and WebSocket
clients: a request's context and a stream's warming-up track are the same neighbour."""

from __future__ import annotations

import json
from collections.abc import Iterator

import httpx
import pytest
from websockets.sync.client import connect

from app.core.contract import DT_S, SCENE_FEATURE_NAMES
from tests.service.real_server import Server, serving
from tests.service.test_scene_stream import LAST, assert_same_predictions, in_frame, position, rest_body

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scene_server(untrained_scene_model, tmp_path_factory) -> Iterator[Server]:
    with serving(untrained_scene_model[0], tmp_path_factory.mktemp("scene") / "serve.log") as s:
        yield s


def test_the_served_model_declares_the_surroundings(scene_server):
    manifest = httpx.get(scene_server.url + "/v1/model").json()
    assert tuple(manifest["contract"]["features"]) == SCENE_FEATURE_NAMES


def test_rest_context_and_a_warming_up_stream_track_give_the_same_answer(scene_server):
    with connect(scene_server.url.replace("http://", "ws://") + "/v1/stream") as ws:
        for k in range(LAST + 1):
            samples = [
                dict(zip(("track_id", "x", "y"), (tid, *position(tid, k)), strict=True))
                for tid in "abc"
                if in_frame(tid, k, late=True)
            ]
            ws.send(json.dumps({"t": round(DT_S * k, 6), "tracks": samples}))
            answer = json.loads(ws.recv(timeout=10))
    assert answer["warming_up"] == ["c"]
    r = httpx.post(scene_server.url + "/v1/predict", json=rest_body())
    assert r.status_code == 200, r.text
    assert_same_predictions(answer["predictions"], r.json()["predictions"])
    alone = httpx.post(scene_server.url + "/v1/predict", json=rest_body(context="")).json()["predictions"]
    assert alone[0]["modes"] != r.json()["predictions"][0]["modes"]  # c, ahead of a, is seen by it
