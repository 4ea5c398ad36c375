"""OpenAPI completeness and the Prometheus metrics."""

from __future__ import annotations

import pytest

from app.schemas import PredictRequest, PredictResponse, StreamAnswer, StreamFrame


@pytest.fixture
def openapi(client) -> dict:
    return client.get("/openapi.json").json()


def test_every_body_has_a_schema_and_an_example(openapi):
    schemas = openapi["components"]["schemas"]
    for name in ("PredictRequest", "PredictResponse", "StreamFrame", "StreamAnswer", "ErrorResponse", "Readiness"):
        assert name in schemas, name
    predict = openapi["paths"]["/v1/predict"]["post"]
    request = predict["requestBody"]["content"]["application/json"]
    assert request["schema"] == {"$ref": "#/components/schemas/PredictRequest"}
    assert request["examples"]
    assert predict["responses"]["200"]["content"]["application/json"]["schema"]["$ref"].endswith("PredictResponse")
    for status in ("413", "422", "503"):
        error = predict["responses"][status]["content"]["application/json"]
        assert error["schema"]["$ref"].endswith("ErrorResponse") and error["example"]["error"]["code"]
    for path in ("/healthz", "/readyz", "/v1/model"):
        assert openapi["paths"][path]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    for name in ("PredictRequest", "PredictResponse", "StreamFrame", "StreamAnswer", "Health", "Readiness"):
        assert schemas[name].get("examples"), name
    assert "/v1/stream" in openapi["info"]["description"]


@pytest.mark.parametrize("model", [PredictRequest, PredictResponse, StreamFrame, StreamAnswer])
def test_the_examples_are_valid_bodies(model):
    for example in model.model_config["json_schema_extra"]["examples"]:
        model.model_validate(example)


def test_metrics_count_requests_stages_and_batches(client, make_history):
    client.post("/v1/predict", json={"tracks": [{"track_id": "1", **make_history()}]})
    client.post("/v1/predict", json={"tracks": []})
    text = client.get("/metrics").text
    assert 'trajpred_http_requests_total{method="POST",route="/v1/predict",status="200"} 1.0' in text
    assert 'trajpred_http_requests_total{method="POST",route="/v1/predict",status="422"} 1.0' in text
    # validate timed both requests; the refused one never reached the later stages
    for stage, count in (("validate", 2), ("queue_wait", 1), ("inference", 1), ("serialise", 1)):
        assert f'trajpred_stage_duration_seconds_count{{stage="{stage}"}} {count}.0' in text, stage
    assert "trajpred_batch_tracks_count 1.0" in text
    assert 'trajpred_http_request_duration_seconds_bucket{le="+Inf",route="/v1/predict"} 2.0' in text
    assert "trajpred_model_ready 1.0" in text
    assert 'trajpred_model_info{name="untrained",version="test"} 1.0' in text
    assert "trajpred_open_streams 0.0" in text
    assert "trajpred_stream_tracks 0.0" in text


def test_unmatched_paths_do_not_create_a_label_each(client):
    for path in ("/a", "/b", "/c"):
        client.get(path)
    text = client.get("/metrics").text
    assert 'trajpred_http_requests_total{method="GET",route="unmatched",status="404"} 3.0' in text
