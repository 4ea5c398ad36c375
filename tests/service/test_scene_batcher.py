"""The batcher and a scene's surroundings: computed once per submission over its whole scene, however
it is split across batches and workers, each batch given its own rows; none for a model without."""

from __future__ import annotations

import asyncio
import threading
import time
from collections import Counter

import numpy as np
import pytest

from app.core.contract import HISTORY_STEPS, HORIZON_STEPS
from app.core.surroundings import N_SURROUNDING
from app.predictor import Predictions
from app.scene import Scene


def scene(values, context: int = 0) -> Scene:
    """Tracks whose last y is the given value (answers trace back to their rows), and `context`
    context tracks seen for one step."""
    y = np.repeat(np.asarray(values, dtype=float)[:, None], HISTORY_STEPS, axis=1)
    context_y = np.full((context, HISTORY_STEPS), np.nan)
    context_y[:, -1] = 0.0
    return Scene(tuple(map(str, range(len(y)))), np.zeros_like(y), y, context_x=context_y.copy(), context_y=context_y)


class CountingNeighbours:
    """scene -> (N, T, N_SURROUNDING) whose every entry of row i is the scene's row i's last y, so
    that a batch's rows show whose they are; counts its calls per scene, slowly (the pause lets a
    second worker reach the same scene while the first computes)."""

    def __init__(self, pause_s: float = 0.03, fail_on: float | None = None):
        self.calls: Counter[int] = Counter()
        self.threads: list[str] = []
        self.pause_s = pause_s
        self.fail_on = fail_on
        self.lock = threading.Lock()

    def __call__(self, s: Scene) -> np.ndarray:
        with self.lock:
            self.calls[id(s)] += 1
            self.threads.append(threading.current_thread().name)
        time.sleep(self.pause_s)
        if self.fail_on is not None and np.any(s.y[:, -1] == self.fail_on):
            raise RuntimeError("surroundings bug")
        return np.broadcast_to(s.y[:, -1, None, None], (len(s), HISTORY_STEPS, N_SURROUNDING)).astype(np.float32)


class EchoPredict:
    """predict(x, y, markings, neighbours): mode_x[:, :, 0] = neighbours[:, 0, 0] (NaN without),
    mode_y[:, :, 0] = y[:, -1]; records the batch sizes and threads."""

    def __init__(self):
        self.sizes: list[int] = []
        self.threads: set[str] = set()
        self.got_none = 0
        self.lock = threading.Lock()

    def __call__(self, x, y, markings=None, neighbours=None) -> Predictions:
        with self.lock:
            self.sizes.append(len(x))
            self.threads.add(threading.current_thread().name)
            self.got_none += neighbours is None
        time.sleep(0.005)  # long enough for the other worker to take the next piece meanwhile
        n = len(x)
        ones = np.ones((n, 3, HORIZON_STEPS))
        first = np.full(n, np.nan) if neighbours is None else neighbours[:, 0, 0].astype(float)
        if neighbours is not None:
            assert neighbours.shape == (n, HISTORY_STEPS, N_SURROUNDING)
        return Predictions(
            np.full((n, 3), 1 / 3), first[:, None, None] * ones, y[:, -1, None, None] * ones, np.arange(50)
        )


def echoed(predictions: Predictions) -> tuple[list[float], list[float]]:
    """(the neighbours each row got, each row's last y)."""
    return predictions.mode_x[:, 0, 0].tolist(), predictions.mode_y[:, 0, 0].tolist()


def test_a_split_submission_has_its_surroundings_computed_once_and_each_batch_gets_its_rows(make_batcher):
    neighbours, predict = CountingNeighbours(), EchoPredict()
    batcher = make_batcher(predict, neighbours=neighbours, workers=2, max_batch_tracks=2)
    scenes = [scene(np.arange(10.0) + 100 * k, context=3) for k in range(3)]

    async def main():
        return await asyncio.gather(*(batcher.submit(s, echoed) for s in scenes))

    for k, (got_neighbours, got_y) in enumerate(asyncio.run(main())):
        want = (np.arange(10.0) + 100 * k).tolist()
        assert got_y == want
        assert got_neighbours == want  # every row got its own track's surroundings
    assert sorted(neighbours.calls.values()) == [1, 1, 1], neighbours.calls  # once per submission
    assert max(predict.sizes) == 2 and len(predict.threads) == 2  # split into batches, on both workers


def test_a_failing_surroundings_computation_fails_its_submission_only_once(make_batcher):
    neighbours = CountingNeighbours(fail_on=13.0)
    batcher = make_batcher(EchoPredict(), neighbours=neighbours, workers=2, max_batch_tracks=2)
    bad, good = scene([13.0, 1.0, 2.0, 3.0, 4.0, 5.0]), scene([7.0, 8.0, 9.0])

    async def main():
        return await asyncio.gather(batcher.submit(bad, echoed), batcher.submit(good, echoed), return_exceptions=True)

    failed, answered = asyncio.run(main())
    assert isinstance(failed, RuntimeError) and "surroundings bug" in str(failed)
    assert answered == ([7.0, 8.0, 9.0], [7.0, 8.0, 9.0])
    assert neighbours.calls[id(bad)] == 1  # its other pieces were dropped, not computed again
    # ... and the batcher goes on.
    assert asyncio.run(batcher.submit(scene([21.0]), echoed)) == ([21.0], [21.0])


def test_an_inline_submission_computes_its_surroundings_on_the_callers_thread(make_batcher):
    neighbours, predict = CountingNeighbours(pause_s=0.0), EchoPredict()
    batcher = make_batcher(predict, neighbours=neighbours, workers=1, inline_max_tracks=4)
    assert asyncio.run(batcher.submit(scene([3.0, 4.0], context=2), echoed, alone=True)) == ([3.0, 4.0], [3.0, 4.0])
    assert neighbours.threads == [threading.current_thread().name]
    assert predict.threads == {threading.current_thread().name}


def test_without_a_neighbours_function_predict_gets_none(make_batcher):
    predict = EchoPredict()
    batcher = make_batcher(predict, workers=2, max_batch_tracks=2)
    got_neighbours, got_y = asyncio.run(batcher.submit(scene([1.0, 2.0, 3.0], context=2), echoed))
    assert got_y == [1.0, 2.0, 3.0] and np.isnan(got_neighbours).all()
    assert predict.got_none == len(predict.sizes) == 2


class SceneSpy:
    """A real predictor whose scene_neighbours counts its calls (and may refuse to be called)."""

    def __init__(self, inner, refuse: bool = False):
        self.inner, self.refuse = inner, refuse
        self.manifest, self.default_markings = inner.manifest, inner.default_markings
        self.name, self.version = inner.name, inner.version
        self.scenes: list[int] = []
        self.lock = threading.Lock()

    def predict(self, x, y, markings=None, neighbours=None):
        return self.inner.predict(x, y, markings, neighbours)

    def scene_neighbours(self, s: Scene):
        if self.refuse:
            raise AssertionError("surroundings computed for a model without them")
        with self.lock:
            self.scenes.append(len(s))
        return self.inner.scene_neighbours(s)


@pytest.fixture(scope="module")
def scene_predictor(untrained_scene_model):
    from app.predictor import Predictor

    return Predictor(untrained_scene_model[0])


def _tracks(make_history, n: int) -> list[dict]:
    return [{"track_id": str(i), **make_history(lane=i % 7, y0=10.0 * i)} for i in range(n)]


def test_the_service_computes_a_large_requests_surroundings_once(make_client, scene_predictor, make_history):
    spy = SceneSpy(scene_predictor)
    client = make_client(served=spy, workers=2, max_batch_tracks=16, inline_max_tracks=0)
    r = client.post("/v1/predict", json={"tracks": _tracks(make_history, 64)})
    assert r.status_code == 200, r.text
    assert spy.scenes == [64]
    # The answer is that of the whole scene, not of each 16-track batch on its own.
    want = scene_predictor.predict_scene(
        Scene(
            tuple(t["track_id"] for t in _tracks(make_history, 64)),
            np.array([t["x"] for t in _tracks(make_history, 64)]),
            np.array([t["y"] for t in _tracks(make_history, 64)]),
        )
    )
    got = np.array([p["intention"]["keep"] for p in r.json()["predictions"]])
    np.testing.assert_allclose(got, want.probabilities[:, 0], atol=1e-5)


def test_the_service_never_computes_surroundings_for_an_eight_feature_model(make_client, predictor, make_history):
    client = make_client(served=SceneSpy(predictor, refuse=True), workers=2, max_batch_tracks=16)
    body = {"tracks": _tracks(make_history, 20), "context": [{"track_id": "c", "x": [5.0], "y": [50.0]}]}
    assert client.post("/v1/predict", json=body).status_code == 200
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_json({"t": 0.0, "tracks": [{"track_id": "a", "x": 5.0, "y": 1.0}]})
        assert ws.receive_json()["warming_up"] == ["a"]
