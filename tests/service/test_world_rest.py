"""POST /v1/predict with a road in world coordinates, in process: the answer in the world, its
invariance to moving the whole scene, and every refusal naming its field."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from world_scene import MODEL_MARKINGS, arc_line, arc_world, moved, road_track

from app import world
from app.core import reference_line as rl
from app.render import ANSWER_DECIMALS
from app.schemas import PredictResponse
from app.validation import parse_predict_request

ROUNDING_M = 0.5 * 10.0**-ANSWER_DECIMALS + 1e-6  # answers are given to the millimetre
RADIUS_M = 750.0
LINE = arc_line(RADIUS_M, 800.0, 2.0)  # the road's left edge: the model's markings read from it


def world_track(track_id: str, lane: int, speed: float, s0: float, drift: float = 0.0, radius: float = RADIUS_M):
    d, s = road_track(lane, speed, s0, drift)
    x, y = arc_world(s, d, radius)
    return {"track_id": track_id, "x": x.round(4).tolist(), "y": y.round(4).tolist()}


TRACKS = [world_track("a", 1, 14.0, 100.0), world_track("b", 4, 27.0, 250.0, 0.3), world_track("c", 6, 9.0, 40.0)]


def post(client, body) -> dict:
    r = client.post("/v1/predict", json=body)
    assert r.status_code == 200, r.text
    return r.json()


def expected_world(predictor, body: dict, markings: np.ndarray):
    """What the service should answer, computed from its parts unrounded: the request parsed
    and converted, the predictor on the road frame, the predictions back to the world."""
    batch = parse_predict_request(json.dumps(body).encode(), markings, 1024)
    road = batch.road.markings if batch.road is not None else None
    return world.predictions_to_world(batch.road, predictor.predict(batch.x, batch.y, road))


def test_a_world_request_is_answered_in_world_coordinates(client, predictor):
    body = {"tracks": TRACKS, "road": {"reference_line": LINE, "lane_markings": MODEL_MARKINGS}}
    answer = post(client, body)
    PredictResponse.model_validate(answer)  # what is sent is what OpenAPI documents
    want = expected_world(predictor, body, predictor.default_markings)
    for i, got in enumerate(answer["predictions"]):
        assert got["track_id"] == TRACKS[i]["track_id"]
        by_name = {m["intention"]: m for m in got["modes"]}
        for k, name in enumerate(("keep", "left", "right")):
            np.testing.assert_allclose(by_name[name]["x"], want.mode_x[i, k], atol=ROUNDING_M)
            np.testing.assert_allclose(by_name[name]["y"], want.mode_y[i, k], atol=ROUNDING_M)


def test_the_world_answer_is_the_road_aligned_answer_wrapped_onto_the_curve(client):
    """The same vehicles given road-aligned: the answer, wrapped onto the arc in closed form,
    is the world answer, to within the reference line's own departure from the arc (2 m chords
    on 750 m: 0.7 mm) and float32 noise in the networks."""
    road_aligned = []
    for tid, lane, speed, s0, drift in (("a", 1, 14.0, 100.0, 0.0), ("b", 4, 27.0, 250.0, 0.3)):
        d, s = road_track(lane, speed, s0, drift)
        road_aligned.append({"track_id": tid, "x": d.round(6).tolist(), "y": s.round(6).tolist()})
    flat = post(client, {"tracks": road_aligned})["predictions"]
    curved = post(client, {"tracks": TRACKS[:2], "road": {"reference_line": LINE}})["predictions"]
    for f, c in zip(flat, curved, strict=True):
        for fm, cm in zip(f["modes"], c["modes"], strict=True):
            assert fm["intention"] == cm["intention"]
            x, y = arc_world(np.array(fm["y"]), np.array(fm["x"]), RADIUS_M)
            assert np.hypot(x - cm["x"], y - cm["y"]).max() < 0.01


def test_without_a_road_the_road_aligned_contract_is_unchanged(client, predictor, make_history):
    track = {"track_id": "831", **make_history(lane=2, drift_mps=0.2)}
    got = post(client, {"tracks": [track]})["predictions"][0]
    want = predictor.predict(np.array([track["x"]]), np.array([track["y"]]))
    np.testing.assert_allclose(got["trajectory"]["x"], want.mode_x[0, want.best[0]], atol=ROUNDING_M)


def moved_body(angle: float, shift: tuple[float, float]) -> dict:
    """The scene of TRACKS and LINE rotated by angle (rad) about the origin, then shifted."""
    line = np.array(LINE)
    lx, ly = moved(line[:, 0], line[:, 1], angle, shift)
    tracks = []
    for t in TRACKS:
        x, y = moved(t["x"], t["y"], angle, shift)
        tracks.append({"track_id": t["track_id"], "x": x.tolist(), "y": y.tolist()})
    return {"tracks": tracks, "road": {"reference_line": np.c_[lx, ly].tolist(), "lane_markings": MODEL_MARKINGS}}


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(angle=st.floats(-math.pi, math.pi), dx=st.floats(-1e5, 1e5), dy=st.floats(-1e5, 1e5))
def test_rotating_and_shifting_the_scene_moves_the_answer_with_it_within_a_millimetre(client, predictor, angle, dx, dy):
    """Every predicted position of the moved scene is the moved prediction of the original
    scene within 1 mm: the unrounded original, moved, against the service's rounded answer
    (whose own rounding is at most 0.71 mm)."""
    want = expected_world(predictor, moved_body(0.0, (0.0, 0.0)), predictor.default_markings)
    answer = post(client, moved_body(angle, (dx, dy)))["predictions"]
    for i, got in enumerate(answer):
        for mode in got["modes"]:
            k = ("keep", "left", "right").index(mode["intention"])
            wx, wy = moved(want.mode_x[i, k], want.mode_y[i, k], angle, (dx, dy))
            assert np.hypot(np.array(mode["x"]) - wx, np.array(mode["y"]) - wy).max() <= 1e-3


def test_the_scene_moved_gives_the_same_unrounded_answer_to_a_micrometre(predictor):
    """Below the rendering: the parsed, converted, predicted and converted-back answer of a
    rotated and shifted scene is the original answer moved, to float precision."""
    want = expected_world(predictor, moved_body(0.0, (0.0, 0.0)), predictor.default_markings)
    for angle, shift in ((2.1, (-3.2e4, 7.7e4)), (-0.4, (9.9e4, -1.2e3)), (math.pi, (0.5, 0.25))):
        got = expected_world(predictor, moved_body(angle, shift), predictor.default_markings)
        wx, wy = moved(want.mode_x, want.mode_y, angle, shift)
        assert np.hypot(got.mode_x - wx, got.mode_y - wy).max() < 1e-6
        np.testing.assert_allclose(got.probabilities, want.probabilities, atol=1e-6)


# Refusals -----------------------------------------------------------------------------------------


def good() -> dict:
    return {"tracks": [dict(t) for t in TRACKS[:2]], "road": {"reference_line": [list(p) for p in LINE[:300]]}}


def edit_line(change):
    def edit(body: dict) -> dict:
        body["road"]["reference_line"] = change(body["road"]["reference_line"])
        return body

    return edit


def edit_track(i: int, key: str, change):
    def edit(body: dict) -> dict:
        body["tracks"][i][key] = change(body["tracks"][i][key])
        return body

    return edit


def raw_nan(body: dict) -> bytes:
    body["road"]["reference_line"][3][1] = 1234.5
    return json.dumps(body).replace("1234.5", "NaN").encode()


def _loop(line):  # around a 100 m square and back along the start, 10 m to its left: overlaps itself
    x0, y0 = line[0]
    return [
        [x0, y0],
        [x0 + 200.0, y0],
        [x0 + 200.0, y0 + 100.0],
        [x0 + 100.0, y0 + 100.0],
        [x0 + 100.0, y0 + 10.0],
        [x0 + 600.0, y0 + 10.0],
    ]


BAD_WORLD_INPUTS = [
    # (case, edit of a good body, field the answer must name, words in the message)
    ("one point", edit_line(lambda line: line[:1]), "road.reference_line", "at least 2"),
    (
        "too many points",
        edit_line(lambda line: [[0.01 * k, 0.0] for k in range(rl.MAX_POINTS + 1)]),
        "road.reference_line",
        "at most 5000",
    ),
    ("a point of three numbers", edit_line(lambda line: [line[0] + [1.0]] + line[1:]), "road.reference_line[0]", ""),
    ("a point of one number", edit_line(lambda line: [line[0][:1]] + line[1:]), "road.reference_line[0][1]", ""),
    ("NaN in a point", raw_nan, "road.reference_line[3][1]", ""),
    (
        "absurd coordinate",
        edit_line(lambda line: line[:5] + [[1e300, 0.0]] + line[6:]),
        "road.reference_line[5][0]",
        "",
    ),
    ("repeated point", edit_line(lambda line: line[:10] + [line[9]] + line[10:]), "road.reference_line[10]", "repeats"),
    ("folds back", edit_line(lambda line: line[:20] + [line[5]] + line[20:]), "road.reference_line[19]", "folds back"),
    (
        "bends too sharply",
        edit_line(lambda line: line[:40] + [[line[39][0] + 5.0, line[39][1] + 8.0]]),
        "road.reference_line[39]",
        "bends too sharply",
    ),
    ("comes back near itself", edit_line(_loop), "road.reference_line", "comes back near itself"),
    (
        "too dense",
        edit_line(lambda line: [[0.05 * k, 0.0] for k in range(1000)]),
        "road.reference_line[0]",
        "too dense",
    ),
    (
        "too short for the history",
        edit_line(lambda line: line[:100]),
        "road.reference_line",
        "past the reference line's last point",
    ),
    (
        "starts after the history",
        edit_line(lambda line: line[60:]),
        "road.reference_line",
        "before the reference line's first point",
    ),
    (
        "track too far from the line",
        edit_track(1, "y", lambda y: [v - 60.0 for v in y]),
        "tracks[1]",
        "outside the band",
    ),
    # 10 m towards the centre of the (left-hand) curve: 4 m left of the road's left edge, inside the band
    ("track off the road", edit_track(0, "y", lambda y: [v + 10.0 for v in y]), "tracks[0]", "outside the road"),
    (
        "lane markings per track",
        lambda b: {**b, "tracks": [b["tracks"][0], {**b["tracks"][1], "lane_markings": [0.0, 3.66]}]},
        "tracks[1].lane_markings",
        "not with a road",
    ),
    (
        "bad road markings",
        lambda b: {**b, "road": {**b["road"], "lane_markings": [0.0, 7.3, 3.6]}},
        "road.lane_markings",
        "strictly increasing",
    ),
    ("unknown road field", lambda b: {**b, "road": {**b["road"], "speed_limit": 30}}, "road.speed_limit", ""),
    ("road not an object", lambda b: {**b, "road": [1, 2]}, "road", ""),
]


@pytest.mark.parametrize(
    ("edit", "field", "words"), [c[1:] for c in BAD_WORLD_INPUTS], ids=[c[0] for c in BAD_WORLD_INPUTS]
)
def test_bad_world_input_is_refused_naming_the_field(client, edit, field, words):
    body = edit(good())
    content = body if isinstance(body, bytes) else json.dumps(body).encode()
    r = client.post("/v1/predict", content=content, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    assert error["field"] == field, error
    assert words in error["message"], error
    assert error["code"] == "invalid_input"


def test_a_refused_history_names_its_track_id_and_step(client):
    body = good()
    body["tracks"][1]["y"][30] -= 60.0  # one position far off the road
    error = client.post("/v1/predict", json=body).json()["error"]
    assert (error["field"], error["track_id"]) == ("tracks[1]", "b")
    assert error["message"].startswith("tracks[1]: step 30, (")
    body = good()
    body["road"]["reference_line"] = body["road"]["reference_line"][:100]  # 198 m: b starts at 250 m
    error = client.post("/v1/predict", json=body).json()["error"]
    assert (error["field"], error["track_id"]) == ("road.reference_line", "b")
    assert "tracks[1] at step 0" in error["message"]


def test_the_openapi_document_describes_the_road(client):
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    road = schemas["Road"]["properties"]
    assert "direction of travel" in road["reference_line"]["description"]
    assert "to the right of the direction of travel" in road["lane_markings"]["description"]
    assert "world coordinates" in schemas["PredictRequest"]["properties"]["road"]["description"]
    assert "first frame" in schemas["StreamFrame"]["properties"]["road"]["description"]
    examples = schemas["PredictRequest"]["examples"]
    assert any("road" in e for e in examples)
