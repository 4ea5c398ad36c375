"""POST /v1/predict as one scene, in process: context tracks that a model with surroundings sees and
an 8-feature model ignores, and every request that cannot be one scene refused naming its field."""

from __future__ import annotations

import json

import numpy as np
import pytest
from world_scene import MODEL_MARKINGS, arc_line, arc_world, road_track

from app.core.surroundings import scene_surroundings
from app.predictor import Predictor
from app.schemas import PredictRequest, PredictResponse
from app.validation import parse_predict_request

LANE_M = 3.6576
OTHER_ROAD = [0.0, 3.5, 7.0, 10.5, 14.0, 17.5, 21.0]  # not the model's: another road
RADIUS_M = 750.0


@pytest.fixture(scope="module")
def scene_predictor(untrained_scene_model) -> Predictor:
    """The untrained model with surroundings (and spreads) on ONNX Runtime."""
    return Predictor(untrained_scene_model[0])


@pytest.fixture
def scene_client(make_client, scene_predictor):
    return make_client(served=scene_predictor, max_tracks_per_request=4)


def ahead_of(track: dict, gap_m: float, steps: int = 20, track_id: str = "ahead") -> dict:
    """A context vehicle gap_m ahead of `track` in its lane at the same speed, seen for its last `steps`."""
    return {"track_id": track_id, "x": track["x"][-steps:], "y": [v + gap_m for v in track["y"][-steps:]]}


def post(client, body: dict) -> list[dict]:
    r = client.post("/v1/predict", json=body)
    assert r.status_code == 200, r.text
    PredictResponse.model_validate(r.json())
    return r.json()["predictions"]


def positions(prediction: dict) -> np.ndarray:
    """(3, 2, H) every mode's x and y, in INTENTIONS order."""
    modes = {m["intention"]: m for m in prediction["modes"]}
    return np.array([[modes[k]["x"], modes[k]["y"]] for k in ("keep", "left", "right")])


def test_a_vehicle_placed_right_ahead_changes_the_prediction_of_a_model_with_surroundings(scene_client, make_history):
    track = {"track_id": "a", **make_history(lane=2)}
    alone = post(scene_client, {"tracks": [track]})[0]
    followed = post(scene_client, {"tracks": [track], "context": [ahead_of(track, 12.0)]})[0]
    far = post(scene_client, {"tracks": [track], "context": [ahead_of(track, 150.0)]})[0]
    assert [p["track_id"] for p in (alone, followed)] == ["a", "a"]  # context is not answered
    # Through the surroundings only: a vehicle 12 m ahead moves every mode's answer...
    change = np.abs(positions(followed) - positions(alone)).max()
    assert change > 5e-3, change
    assert followed["intention"] != alone["intention"]
    # ... and one beyond NEIGHBOUR_RANGE_M (100 m) is no neighbour at all.
    assert far == alone


def test_an_eight_feature_model_accepts_context_and_ignores_it(client, make_history):
    track = {"track_id": "a", **make_history(lane=2)}
    alone = post(client, {"tracks": [track]})
    assert post(client, {"tracks": [track], "context": [ahead_of(track, 12.0)]}) == alone


def test_the_tracks_of_a_request_are_each_others_surroundings(scene_client, make_history):
    """Sent together, a track and the vehicle ahead of it see each other, as the second seen as
    context only: the first track's answer is the same either way."""
    a = {"track_id": "a", **make_history(lane=2)}
    b = {"track_id": "b", **make_history(lane=2, y0=112.0)}
    together = post(scene_client, {"tracks": [a, b]})
    as_context = post(scene_client, {"tracks": [a], "context": [b]})
    alone = post(scene_client, {"tracks": [a]})
    np.testing.assert_allclose(positions(together[0]), positions(as_context[0]), atol=1e-3 + 1e-6)
    assert np.abs(positions(together[0]) - positions(alone[0])).max() > 5e-3


def test_the_answer_is_the_predictor_on_the_scene_surroundings(scene_client, scene_predictor, make_history):
    """The service's answer is predict() with the surroundings of tracks and context together,
    computed by the core from the request's arrays (context NaN before it was seen)."""
    tracks = [{"track_id": "a", **make_history(lane=1)}, {"track_id": "b", **make_history(lane=2, y0=90.0)}]
    context = [ahead_of(tracks[0], 15.0, steps=7, track_id="c"), ahead_of(tracks[1], -20.0, steps=1, track_id="d")]
    answer = post(scene_client, {"tracks": tracks, "context": context})
    x = np.full((4, 50), np.nan)
    y = np.full((4, 50), np.nan)
    for i, t in enumerate(tracks + context):
        x[i, 50 - len(t["x"]) :], y[i, 50 - len(t["y"]) :] = t["x"], t["y"]
    neighbours = scene_surroundings(x, y, scene_predictor.default_markings)[:2]
    want = scene_predictor.predict(x[:2], y[:2], None, neighbours)
    for i, got in enumerate(answer):
        np.testing.assert_allclose(positions(got)[:, 0], want.mode_x[i], atol=1e-3)
        np.testing.assert_allclose(positions(got)[:, 1], want.mode_y[i], atol=1e-3)


def test_a_model_with_surroundings_keeps_the_model_road_given_explicitly(scene_client, make_history):
    """The model's road sent as lane_markings beside tracks without them is one road, not two."""
    a = {"track_id": "a", **make_history(lane=1)}
    b = {"track_id": "b", **make_history(lane=3), "lane_markings": MODEL_MARKINGS}
    post(scene_client, {"tracks": [a, b]})


def test_an_eight_feature_model_still_predicts_tracks_of_several_roads_without_context(client, make_history):
    a = {"track_id": "a", **make_history(lane=1), "lane_markings": OTHER_ROAD}
    b = {"track_id": "b", **make_history(lane=3)}
    assert [p["track_id"] for p in post(client, {"tracks": [a, b]})] == ["a", "b"]


def test_context_in_world_coordinates_is_converted_like_the_tracks(scene_client):
    """On a curve: the world request with its context answers as the road-aligned one, wrapped
    onto the arc (to within the line's departure from the arc, as in test_world_rest)."""
    d, s = road_track(2, 15.0, 100.0)
    cd, cs = road_track(2, 15.0, 112.0)
    line = arc_line(RADIUS_M, 600.0, 2.0)

    def world(dd, ss):
        wx, wy = arc_world(ss, dd, RADIUS_M)
        return wx.round(4).tolist(), wy.round(4).tolist()

    aligned = {
        "tracks": [{"track_id": "a", "x": d.round(6).tolist(), "y": s.round(6).tolist()}],
        "context": [{"track_id": "c", "x": cd[-20:].round(6).tolist(), "y": cs[-20:].round(6).tolist()}],
    }
    tx, ty = world(d, s)
    cx, cy = world(cd[-20:], cs[-20:])
    curved = {
        "tracks": [{"track_id": "a", "x": tx, "y": ty}],
        "context": [{"track_id": "c", "x": cx, "y": cy}],
        "road": {"reference_line": line},
    }
    flat = post(scene_client, aligned)[0]
    got = post(scene_client, curved)[0]
    without = post(scene_client, {**curved, "context": []})[0]
    for f, c in zip(flat["modes"], got["modes"], strict=True):
        assert f["intention"] == c["intention"]
        x, y = arc_world(np.array(f["y"]), np.array(f["x"]), RADIUS_M)
        assert np.hypot(x - c["x"], y - c["y"]).max() < 0.01
    assert got != without


def test_the_openapi_document_describes_the_context(scene_client):
    openapi = scene_client.get("/openapi.json").json()
    schemas = openapi["components"]["schemas"]
    context = schemas["PredictRequest"]["properties"]["context"]
    assert "not predicted" in context["description"] and "ignores" in context["description"]
    assert schemas["ContextTrack"]["properties"]["x"]["maxItems"] == 50
    assert schemas["ContextTrack"]["properties"]["x"]["minItems"] == 1
    examples = openapi["paths"]["/v1/predict"]["post"]["requestBody"]["content"]["application/json"]["examples"]
    PredictRequest.model_validate(examples["with_context"]["value"])
    assert any("context" in e for e in schemas["PredictRequest"]["examples"])


# Refusals -----------------------------------------------------------------------------------------

SENTINEL = 1234.5


def good(make_history) -> dict:
    """Two tracks on the model's road and two context vehicles, one seen for 2 s, one for 0.1 s."""
    a = {"track_id": "a", **make_history(lane=1)}
    b = {"track_id": "b", **make_history(lane=4)}
    return {"tracks": [a, b], "context": [ahead_of(a, 15.0, 20, "c0"), ahead_of(b, -30.0, 1, "c1")]}


def _set(path: tuple, value):
    def edit(body: dict) -> dict:
        target = body
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value
        return body

    return edit


def _raw(path: tuple, raw: str):
    def edit(body: dict) -> bytes:
        text = json.dumps(_set(path, SENTINEL)(body))
        assert text.count(str(SENTINEL)) == 1
        return text.replace(str(SENTINEL), raw).encode()

    return edit


def _context_of(n: int):
    return lambda body: {**body, "context": [{**body["context"][0], "track_id": f"c{i}"} for i in range(n)]}


BAD_CONTEXT = [
    # (case, edit of a good body, field the answer must name, code)
    ("NaN position", _raw(("context", 0, "x", 3), "NaN"), "context[0].x[3]", "invalid_input"),
    ("infinite position", _raw(("context", 1, "y", 0), "-Infinity"), "context[1].y[0]", "invalid_input"),
    ("absurd position", _set(("context", 0, "y", 5), 1e300), "context[0].y[5]", "invalid_input"),
    ("more than 50 positions", _set(("context", 0, "x"), [5.0] * 51), "context[0].x", "invalid_input"),
    ("no position", _set(("context", 1, "y"), []), "context[1].y", "invalid_input"),
    ("x and y of different lengths", _set(("context", 0, "y"), [100.0] * 19), "context[0].y", "invalid_input"),
    ("off the road", _set(("context", 1, "x"), [40.0]), "context[1].x", "invalid_input"),
    ("an id of a track", _set(("context", 1, "track_id"), "a"), "context[1].track_id", "invalid_input"),
    ("an id twice in the context", _set(("context", 1, "track_id"), "c0"), "context[1].track_id", "invalid_input"),
    (
        "lane markings of its own",
        _set(("context", 0, "lane_markings"), OTHER_ROAD),
        "context[0].lane_markings",
        "invalid_input",
    ),
    ("unknown field", _set(("context", 0, "speed"), 3.0), "context[0].speed", "invalid_input"),
    ("not a list", _set(("context",), {"track_id": "c"}), "context", "invalid_input"),
    ("too many context tracks", _context_of(5), "context", "too_many_tracks"),
    (
        "tracks on another road",
        _set(("tracks", 1, "lane_markings"), OTHER_ROAD),
        "tracks[1].lane_markings",
        "invalid_input",
    ),
]


@pytest.mark.parametrize("served", ["surroundings", "eight features"])
@pytest.mark.parametrize(("edit", "field", "code"), [c[1:] for c in BAD_CONTEXT], ids=[c[0] for c in BAD_CONTEXT])
def test_bad_context_is_refused_naming_the_field(
    make_client, scene_predictor, predictor, make_history, served, edit, field, code
):
    """Whichever the model: a request valid for one is valid for the other."""
    client = make_client(served=scene_predictor if served == "surroundings" else predictor, max_tracks_per_request=4)
    body = edit(good(make_history))
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    r = client.post("/v1/predict", content=content, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    assert error["field"] == field, error
    assert error["code"] == code
    assert error["message"].startswith(field)


def test_four_context_tracks_are_within_the_limit(scene_client, make_history):
    """max_tracks_per_request bounds tracks and context apart: 2 tracks and 4 context tracks pass."""
    body = _context_of(4)(good(make_history))
    assert len(post(scene_client, body)) == 2


def test_a_model_with_surroundings_refuses_tracks_of_two_roads_without_context(scene_client, make_history):
    a = {"track_id": "a", **make_history(lane=1)}
    b = {"track_id": "b", **make_history(lane=2), "lane_markings": OTHER_ROAD}
    r = scene_client.post("/v1/predict", json={"tracks": [a, b]})
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    assert (error["field"], error["track_id"]) == ("tracks[1].lane_markings", "b")
    assert "one scene" in error["message"] and "sees the surrounding vehicles" in error["message"]


def test_a_duplicate_id_names_where_it_was_first(scene_client, make_history):
    body = good(make_history)
    body["context"][1]["track_id"] = "b"
    error = scene_client.post("/v1/predict", json=body).json()["error"]
    assert (error["field"], error["track_id"]) == ("context[1].track_id", "b")
    assert "tracks[1]" in error["message"]


def test_a_world_context_track_off_the_road_is_named_with_its_step(scene_client):
    line = arc_line(RADIUS_M, 600.0, 2.0)
    d, s = road_track(2, 15.0, 100.0)
    tx, ty = arc_world(s, d, RADIUS_M)
    cd, cs = road_track(2, 15.0, 112.0)
    cd[-3] -= 12.0  # 12 m to the left: off the road's left edge (the line) by more than the margin
    cx, cy = arc_world(cs[-5:], cd[-5:], RADIUS_M)
    body = {
        "tracks": [{"track_id": "a", "x": tx.tolist(), "y": ty.tolist()}],
        "context": [{"track_id": "c", "x": cx.tolist(), "y": cy.tolist()}],
        "road": {"reference_line": line},
    }
    error = scene_client.post("/v1/predict", json=body).json()["error"]
    assert (error["field"], error["track_id"]) == ("context[0]", "c"), error
    assert error["message"].startswith("context[0]: step 2, (")  # the third of its five positions


def test_the_parsed_scene_carries_the_context_on_the_grid(scene_predictor, make_history):
    body = good(make_history)
    scene = parse_predict_request(json.dumps(body).encode(), scene_predictor.default_markings, 4, True)
    assert scene.track_ids == ("a", "b") and scene.context_count == 2
    assert np.isnan(scene.context_x[0, :30]).all() and np.isfinite(scene.context_x[0, 30:]).all()
    np.testing.assert_array_equal(scene.context_y[0, 30:], body["context"][0]["y"])
    assert np.isnan(scene.context_y[1, :49]).all() and scene.context_y[1, 49] == body["context"][1]["y"][0]
