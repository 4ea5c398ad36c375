"""Health, readiness and model loading: a model that cannot be served keeps the service up and unready."""

from __future__ import annotations

import json
import logging
import shutil

import pytest
from fastapi.testclient import TestClient

from app.service import create_app
from app.settings import Settings


def test_healthz_and_readyz_with_a_served_model(client):
    assert client.get("/healthz").json() == {"status": "alive"}
    r = client.get("/readyz")
    assert r.status_code == 200
    assert r.json() == {"ready": True, "reason": None, "model": {"name": "untrained", "version": "test"}}


def test_v1_model_is_the_manifest(client, untrained_model_dir):
    manifest = json.loads((untrained_model_dir / "manifest.json").read_text())
    r = client.get("/v1/model")
    assert r.status_code == 200
    assert r.json() == manifest
    assert {"name", "version", "contract", "trained_on", "metrics", "road"} <= set(r.json())


def test_loads_the_newest_version_from_the_model_store(tmp_path, untrained_model_dir, wait_until):
    store = tmp_path / "store"
    for version in ("9", "10"):  # natural order: 10 is newer than 9
        shutil.copytree(untrained_model_dir, store / "untrained" / version)
    manifest = json.loads((store / "untrained" / "10" / "manifest.json").read_text())
    manifest["version"] = "10"
    (store / "untrained" / "10" / "manifest.json").write_text(json.dumps(manifest))
    with TestClient(create_app(Settings(model_store=store))) as client:
        wait_until(lambda: client.get("/readyz").status_code == 200)  # loads in the background
        assert client.get("/v1/model").json()["version"] == "10"


def _broken_model(tmp_path, untrained_model_dir, breakage: str):
    model_dir = tmp_path / "broken"
    shutil.copytree(untrained_model_dir, model_dir)
    manifest_path = model_dir / "manifest.json"
    if breakage == "contract":
        manifest = json.loads(manifest_path.read_text())
        manifest["contract"]["history_steps"] = 30
        manifest_path.write_text(json.dumps(manifest))
    elif breakage == "corrupt onnx":
        (model_dir / "trajectory.onnx").write_bytes(b"not a protobuf")
    elif breakage == "no manifest":
        manifest_path.unlink()
    return model_dir


@pytest.mark.parametrize(
    ("breakage", "reason_part"),
    [
        ("contract", "contract.history_steps is 30"),
        ("corrupt onnx", "cannot load model"),
        ("no manifest", "no manifest"),
    ],
)
def test_a_model_that_cannot_be_served_keeps_the_service_unready(
    tmp_path, untrained_model_dir, wait_until, caplog, breakage, reason_part
):
    model_dir = _broken_model(tmp_path, untrained_model_dir, breakage)
    with caplog.at_level(logging.ERROR, logger="trajpred.service"):
        with TestClient(create_app(Settings(model_dir=model_dir))) as client:
            wait_until(lambda: client.get("/readyz").json()["reason"] != "loading model")
            r = client.get("/readyz")
            assert r.status_code == 503
            assert reason_part in r.json()["reason"]
            assert client.get("/healthz").status_code == 200
            predict = client.post("/v1/predict", json={"tracks": []})
            assert predict.status_code == 503
            assert predict.headers["retry-after"] == "1"
            assert predict.json()["error"]["code"] == "model_not_ready"
            with client.websocket_connect("/v1/stream") as ws:
                assert ws.receive_json()["error"]["code"] == "model_not_ready"
    lines = [r.getMessage() for r in caplog.records if r.name == "trajpred.service"]
    assert len(lines) == 1 and "\n" not in lines[0] and reason_part in lines[0], lines


def test_an_empty_model_store_says_so(tmp_path, wait_until):
    with TestClient(create_app(Settings(model_store=tmp_path))) as client:
        wait_until(lambda: client.get("/readyz").json()["reason"] != "loading model")
        assert "holds no model" in client.get("/readyz").json()["reason"]


def test_unknown_routes_and_methods_answer_in_the_error_envelope(client):
    assert client.get("/v2/nothing").json()["error"]["code"] == "not_found"
    r = client.get("/v1/predict")
    assert r.status_code == 405
    assert r.json()["error"]["code"] == "method_not_allowed"
