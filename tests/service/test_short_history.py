"""Short histories (1 to 5 s) in the service, in process: REST histories of 10 to 50 steps for a model
that takes them and a 422 naming the field and the minimum for one that does not, `history_steps` in
every answer, the stream predicting a track from its min_history_steps-th frame, and a lone vehicle's
surroundings unknown over REST but observed in a stream frame."""

from __future__ import annotations

import asyncio
import json

import numpy as np
import pytest

from app.core.contract import DT_S, HISTORY_STEPS, MIN_HISTORY_STEPS
from app.core.surroundings import scene_surroundings
from app.predictor import Predictor
from app.render import ANSWER_DECIMALS
from app.scene import Scene
from app.schemas import PredictResponse, StreamAnswer, StreamFrame
from app.stream import StreamSession, StreamState
from app.validation import parse_predict_request

ROUNDING_M = 0.5 * 10.0**-ANSWER_DECIMALS + 1e-6  # answers are given to the millimetre
LANE_M = 3.6576
MARKINGS = np.array([round(LANE_M * k, 4) for k in range(8)])  # the untrained models' road


@pytest.fixture(scope="module")
def short_predictor(untrained_short_model) -> Predictor:
    """Short histories, surroundings and spreads: the short-history model the service may ship."""
    return Predictor(untrained_short_model[0])


@pytest.fixture(scope="module")
def short_own_predictor(untrained_short_own_model) -> Predictor:
    """Short histories, the target's own motion only."""
    return Predictor(untrained_short_own_model[0])


@pytest.fixture
def short_client(make_client, short_predictor):
    return make_client(served=short_predictor)


def track(track_id: str, steps: int, lane: int = 1, speed: float = 15.0, drift: float = 0.2) -> dict:
    """A vehicle's last `steps` positions (oldest first, the last now), 0.4 m off its lane's centre."""
    k = np.arange(HISTORY_STEPS - steps, HISTORY_STEPS)
    x = (lane + 0.4) * LANE_M + drift * DT_S * k
    y = 60.0 + speed * DT_S * k + 0.05 * (DT_S * k) ** 2
    return {"track_id": track_id, "x": x.round(4).tolist(), "y": y.round(4).tolist()}


def padded(tracks: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    """(N, HISTORY_STEPS) x, y of the tracks, NaN before each one's first position: built here by hand."""
    x = np.full((len(tracks), HISTORY_STEPS), np.nan)
    y = np.full((len(tracks), HISTORY_STEPS), np.nan)
    for i, t in enumerate(tracks):
        x[i, HISTORY_STEPS - len(t["x"]) :] = t["x"]
        y[i, HISTORY_STEPS - len(t["y"]) :] = t["y"]
    return x, y


def post(client, body: dict) -> list[dict]:
    r = client.post("/v1/predict", json=body)
    assert r.status_code == 200, r.text
    PredictResponse.model_validate(r.json())  # history_steps as OpenAPI documents it
    return r.json()["predictions"]


def assert_answers(got: list[dict], want, abs_p: float = 1e-6, atol_m: float = ROUNDING_M) -> None:
    """Every mode of every answer against Predictions `want` (INTENTIONS order), spreads included."""
    for i, answer in enumerate(got):
        for k, name in enumerate(("keep", "left", "right")):
            assert answer["intention"][name] == pytest.approx(want.probabilities[i, k], abs=abs_p)
        for mode in answer["modes"]:
            k = ("keep", "left", "right").index(mode["intention"])
            np.testing.assert_allclose(mode["x"], want.mode_x[i, k], atol=atol_m)
            np.testing.assert_allclose(mode["y"], want.mode_y[i, k], atol=atol_m)
            if want.sigma_x is not None:
                np.testing.assert_allclose(mode["sigma_x"], np.maximum(want.sigma_x[i, k], 1e-3), atol=atol_m)


# REST ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("steps", [MIN_HISTORY_STEPS, 25, HISTORY_STEPS])
def test_a_short_history_model_answers_histories_of_10_to_50_steps_saying_how_many(short_client, steps):
    (answer,) = post(short_client, {"tracks": [track("831", steps)]})
    assert answer["track_id"] == "831" and answer["history_steps"] == steps


def test_one_request_mixes_history_lengths_each_answered_with_its_own(short_client):
    tracks = [track("a", 10, lane=1), track("b", 50, lane=3), track("c", 25, lane=5), track("d", 13, lane=2)]
    answers = post(short_client, {"tracks": tracks})
    assert [(p["track_id"], p["history_steps"]) for p in answers] == [("a", 10), ("b", 50), ("c", 25), ("d", 13)]


@pytest.mark.parametrize("served", ["short_own_predictor", "short_predictor"])
def test_a_short_history_answer_is_the_pipeline_on_the_nan_padded_arrays(make_client, request, served):
    predictor = request.getfixturevalue(served)
    tracks = [track("a", 10, lane=1), track("b", 50, lane=3, speed=22.0), track("c", 25, lane=2, drift=-0.3)]
    answers = post(make_client(served=predictor), {"tracks": tracks})
    x, y = padded(tracks)
    # The request is one scene of three vehicles: observed surroundings, each the others' neighbour.
    neighbours = scene_surroundings(x, y, MARKINGS) if predictor.uses_surroundings else None
    assert_answers(answers, predictor.predict(x, y, None, neighbours))
    # and not the answer to a's whole history: the model saw the short one
    whole = [track("a", HISTORY_STEPS, lane=1), *tracks[1:]]
    assert answers[0]["modes"] != post(make_client(served=predictor), {"tracks": whole})[0]["modes"]


def test_a_short_history_answer_equals_the_offline_pytorch_networks(
    make_client, short_own_predictor, untrained_short_own_model
):
    """The ONNX graphs' masking of the steps before a short history is PyTorch's."""
    import torch

    from app.core.contract import SHORT_FEATURE_NAMES
    from app.predictor import PredictionPipeline

    _, intention_net, trajectory_net = untrained_short_own_model

    def torch_fn(forward):
        def run(features: np.ndarray):
            with torch.no_grad():
                out = forward(torch.from_numpy(features))
            return tuple(o.numpy() for o in out) if isinstance(out, tuple) else out.numpy()

        return run

    offline = PredictionPipeline(
        torch_fn(intention_net), torch_fn(trajectory_net.forward_with_spreads), MARKINGS, SHORT_FEATURE_NAMES
    )
    tracks = [track("a", 10), track("b", 31, lane=4, speed=25.0, drift=-0.4)]
    answers = post(make_client(served=short_own_predictor), {"tracks": tracks})
    assert_answers(answers, offline.predict(*padded(tracks)), abs_p=1e-4, atol_m=1e-4 + ROUNDING_M)


@pytest.mark.parametrize(
    ("tracks", "field", "message"),
    [
        ([track("a", 20)], "tracks[0].x", "this model needs 50 history steps; got 20"),
        ([track("a", 50), track("b", 10, lane=3)], "tracks[1].x", "this model needs 50 history steps; got 10"),
        ([track("a", 50), track("b", 49, lane=3)], "tracks[1].x", "this model needs 50 history steps; got 49"),
        ([track("a", 50) | {"y": track("a", 30)["y"]}], "tracks[0].y", "this model needs 50 history steps; got 30"),
    ],
    ids=["20 steps", "the second track, 10 steps", "one step short", "y short"],
)
def test_an_older_model_refuses_a_short_history_naming_the_field_and_its_minimum(client, tracks, field, message):
    r = client.post("/v1/predict", json={"tracks": tracks})
    assert r.status_code == 422, r.text
    error = r.json()["error"]
    assert error["field"] == field and error["message"] == f"{field}: {message}"
    assert error["track_id"] == tracks[int(field[7])]["track_id"]


def test_an_older_model_answers_whole_histories_with_history_steps_50(client, predictor):
    tracks = [track("a", 50), track("b", 50, lane=4)]
    answers = post(client, {"tracks": tracks})
    assert [p["history_steps"] for p in answers] == [HISTORY_STEPS, HISTORY_STEPS]
    assert_answers(answers, predictor.predict(*padded(tracks)))


def _lengths(x_steps: int, y_steps: int) -> dict:
    t = track("a", max(x_steps, y_steps))
    return {"tracks": [{"track_id": "a", "x": t["x"][-x_steps:], "y": t["y"][-y_steps:]}]}


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (_lengths(20, 21), "tracks[0].y"),
        (_lengths(50, 30), "tracks[0].y"),
        (_lengths(9, 9), "tracks[0].x"),  # below the contract's shortest history: the schema's bound
        (_lengths(51, 51), "tracks[0].x"),
    ],
    ids=["y one longer", "y shorter than a whole x", "9 steps", "51 steps"],
)
def test_histories_of_the_wrong_lengths_are_refused_naming_the_field(short_client, body, field):
    r = short_client.post("/v1/predict", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["error"]["field"] == field


def test_a_short_world_history_is_answered_in_the_world_with_its_history_steps(short_client, short_predictor):
    # A straight reference line along the world's x axis: road-aligned (d, s) is world (s, -d).
    line = [[0.0, 0.0], [1000.0, 0.0]]
    road_aligned = [track("a", 12, lane=2), track("b", 40, lane=4)]
    in_world = [{"track_id": t["track_id"], "x": t["y"], "y": [-v for v in t["x"]]} for t in road_aligned]
    got = post(short_client, {"tracks": in_world, "road": {"reference_line": line}})
    flat = post(short_client, {"tracks": road_aligned})
    assert [p["history_steps"] for p in got] == [12, 40]
    for g, f in zip(got, flat, strict=True):
        for gm, fm in zip(g["modes"], f["modes"], strict=True):
            np.testing.assert_allclose(gm["x"], fm["y"], atol=2 * ROUNDING_M)
            np.testing.assert_allclose(gm["y"], -np.array(fm["x"]), atol=2 * ROUNDING_M)


# Surroundings of a lone vehicle -------------------------------------------------------------


def test_a_lone_rest_track_has_unknown_surroundings_a_lone_stream_vehicle_observed_ones(short_client, short_predictor):
    alone = track("a", 20)
    scene = parse_predict_request(json.dumps({"tracks": [alone]}).encode(), MARKINGS, 8, True, MIN_HISTORY_STEPS)
    assert not scene.surroundings_observed and scene.history_steps.tolist() == [20]
    two = parse_predict_request(
        json.dumps({"tracks": [alone, track("b", 10, lane=4)]}).encode(), MARKINGS, 8, True, MIN_HISTORY_STEPS
    )
    assert two.surroundings_observed

    # The same vehicle alone in 20 stream frames: a sensor frame, where it is alone on the road.
    with short_client.websocket_connect("/v1/stream") as ws:
        for k in range(20):
            sample = {"track_id": "a", "x": alone["x"][k], "y": alone["y"][k]}
            ws.send_text(json.dumps({"t": round(DT_S * k, 6), "tracks": [sample]}))
            streamed = ws.receive_json()
    assert streamed["predictions"][0]["history_steps"] == 20
    (posted,) = post(short_client, {"tracks": [alone]})
    x, y = padded([alone])
    assert_answers(
        [streamed["predictions"][0]], short_predictor.predict(x, y, None, scene_surroundings(x, y, MARKINGS))
    )
    assert_answers([posted], short_predictor.predict(x, y))  # no neighbours given: unknown
    assert streamed["predictions"][0]["modes"] != posted["modes"]  # the model tells the two apart


def test_every_stream_scene_is_a_sensor_frame():
    submitted: list[Scene] = []

    async def submit(scene, finish, **_):
        submitted.append(scene)
        return b"{}"

    async def main() -> None:
        state = StreamState(MARKINGS, max_tracks=8, track_timeout_s=1.0, min_steps=MIN_HISTORY_STEPS)
        session = StreamSession(state, submit, 1 << 20)
        for k in range(MIN_HISTORY_STEPS):
            frame = {"t": DT_S * k, "tracks": [{"track_id": "a", "x": 5.0, "y": 1.5 * k}]}
            await session.handle(json.dumps(frame))

    asyncio.run(main())
    (scene,) = submitted  # one vehicle, predicted at its 10th frame
    assert scene.sensor_frame and scene.surroundings_observed and len(scene) == 1
    assert scene.history_steps.tolist() == [MIN_HISTORY_STEPS]


# The stream ---------------------------------------------------------------------------------


def position(tid: str, k: int) -> tuple[float, float]:
    """Vehicle `tid` at frame k: its own lane, 15 m/s, a slight drift (b and c 30 m apart from a)."""
    lane = "abc".index(tid) + 1
    return round((lane + 0.4) * LANE_M + 0.01 * k, 4), round(30.0 * lane + 1.5 * k, 4)


def stream(client, frames: int, late: dict[str, int] | None = None) -> list[dict]:
    """Every answer of a stream of a (from frame 0) and the `late` tracks (from their first frame)."""
    firsts = {"a": 0, **(late or {})}
    answers = []
    with client.websocket_connect("/v1/stream") as ws:
        for k in range(frames):
            samples = [
                dict(zip(("track_id", "x", "y"), (tid, *position(tid, k)), strict=True))
                for tid, first in firsts.items()
                if k >= first
            ]
            ws.send_text(json.dumps({"t": round(10.0 + DT_S * k, 6), "tracks": samples}))
            answer = ws.receive_json()
            StreamAnswer.model_validate(answer)
            answers.append(answer)
    return answers


@pytest.mark.parametrize(("served", "first"), [("short_predictor", MIN_HISTORY_STEPS), ("predictor", HISTORY_STEPS)])
def test_a_new_track_is_predicted_from_the_models_shortest_history_on(make_client, request, served, first):
    answers = stream(make_client(served=request.getfixturevalue(served)), HISTORY_STEPS + 5)
    for k, answer in enumerate(answers):
        if k < first - 1:
            assert (answer["predictions"], answer["warming_up"]) == ([], ["a"]), k
        else:
            (p,) = answer["predictions"]
            assert answer["warming_up"] == [] and p["history_steps"] == min(k + 1, HISTORY_STEPS), k


def test_a_short_stream_window_is_the_tracks_last_steps_nan_before(make_client, short_predictor):
    """The answer at c's 10th frame is the prediction of the NaN-padded windows of the scene, with
    a and b (seen longer) beside it; the same scene over REST gives the same answer."""
    client = make_client(served=short_predictor)
    last = 30  # a seen for 31 frames, b for 21, c for 10
    answers = stream(client, last + 1, late={"b": 10, "c": 21})
    assert (answers[18]["warming_up"], answers[19]["warming_up"]) == (["b"], [])  # b predicted from its 10th frame
    assert answers[21]["warming_up"] == ["c"] and answers[29]["warming_up"] == ["c"]
    final = answers[last]
    assert [(p["track_id"], p["history_steps"]) for p in final["predictions"]] == [("a", 31), ("b", 21), ("c", 10)]
    tracks = []
    for tid, first in (("a", 0), ("b", 10), ("c", 21)):
        x, y = zip(*(position(tid, k) for k in range(first, last + 1)), strict=True)
        tracks.append({"track_id": tid, "x": list(x), "y": list(y)})
    x, y = padded(tracks)
    assert_answers(final["predictions"], short_predictor.predict(x, y, None, scene_surroundings(x, y, MARKINGS)))
    # the same scene over REST: the same answer
    posted = post(client, {"tracks": tracks})
    assert [p["history_steps"] for p in posted] == [31, 21, 10]
    for s, p in zip(final["predictions"], posted, strict=True):
        for sm, pm in zip(s["modes"], p["modes"], strict=True):
            np.testing.assert_allclose(sm["y"], pm["y"], atol=2 * ROUNDING_M)


def test_warming_up_tracks_stay_the_context_of_a_short_history_model(make_client, short_predictor):
    client = make_client(served=short_predictor)
    with_b = stream(client, 30, late={"b": 25})[-1]  # b, 30 m ahead in the lane to the right, seen for 5 frames
    without_b = stream(client, 30)[-1]
    assert with_b["warming_up"] == ["b"] and [p["track_id"] for p in with_b["predictions"]] == ["a"]
    assert with_b["predictions"][0]["modes"] != without_b["predictions"][0]["modes"]


# StreamState alone --------------------------------------------------------------------------


def at(t: float, track_id: str = "a", x: float = 5.0) -> StreamFrame:
    return StreamFrame.model_validate({"t": t, "tracks": [{"track_id": track_id, "x": x, "y": 15.0 * t}]})


@pytest.mark.parametrize(("hz", "ready_at_frame"), [(10, 10), (25, 23), (30, 27)])
def test_a_track_is_ready_once_its_samples_span_the_shortest_history(hz, ready_at_frame):
    s = StreamState(MARKINGS, max_tracks=8, track_timeout_s=1.0, min_steps=MIN_HISTORY_STEPS)
    first_ready = next(k + 1 for k in range(100) if s.apply(at(k / hz)).ready)
    # 10 steps span 0.9 s, less half a step of tolerance 0.85 s: at 25 Hz the 23rd frame spans
    # 0.88 s (the 22nd 0.84 s), at 30 Hz the 27th 0.867 s (the 26th 0.833 s)
    assert first_ready == ready_at_frame


def test_a_short_window_holds_the_resampled_samples_after_nan():
    s = StreamState(MARKINGS, max_tracks=8, track_timeout_s=1.0, min_steps=MIN_HISTORY_STEPS)
    times = 3.0 + DT_S * np.arange(17) + np.random.default_rng(1).uniform(-0.02, 0.02, 17)
    for t in times:
        update = s.apply(at(float(t)))
    assert update.ready == ["a"] and update.history_steps.tolist() == [17]
    grid = times[-1] - DT_S * np.arange(HISTORY_STEPS - 1, -1, -1)
    assert np.isnan(update.x[0, :-17]).all() and np.isnan(update.y[0, :-17]).all()
    np.testing.assert_allclose(update.x[0, -17:], 5.0)
    np.testing.assert_allclose(update.y[0, -16:], 15.0 * grid[-16:], atol=1e-9)  # linear: exact inside
    for t in 3.0 + DT_S * np.arange(17, 80):
        update = s.apply(at(float(t)))
    assert update.history_steps.tolist() == [HISTORY_STEPS] and np.isfinite(update.x).all()


def test_min_steps_must_lie_within_the_window():
    with pytest.raises(ValueError, match="min_steps"):
        StreamState(MARKINGS, max_tracks=8, track_timeout_s=1.0, min_steps=HISTORY_STEPS + 1)
