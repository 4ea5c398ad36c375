"""The micro-batcher with a fake predictor that records every call."""

from __future__ import annotations

import asyncio
import threading
import time

import numpy as np
import pytest

from app.batcher import Batcher
from app.core.contract import HISTORY_STEPS, HORIZON_STEPS
from app.errors import Overloaded, ShuttingDown
from app.predictor import Predictions
from app.scene import Scene


class RecordingPredict:
    """predict(x, y, markings): mode_y[:, :, 0] = y[:, -1], so each answer shows whose row it is."""

    def __init__(self, gate: threading.Event | None = None, fail_on: float | None = None):
        self.calls: list[tuple[int, tuple | None]] = []
        self.threads: list[str] = []  # name of the thread each call ran on
        self.entered = threading.Event()  # set once a worker is inside predict
        self.gate = gate
        self.fail_on = fail_on
        self.lock = threading.Lock()

    def __call__(self, x, y, markings=None, neighbours=None) -> Predictions:
        self.entered.set()
        if self.gate is not None:
            self.gate.wait(10.0)
        with self.lock:
            self.calls.append((len(x), None if markings is None else tuple(markings)))
            self.threads.append(threading.current_thread().name)
        if self.fail_on is not None and np.any(y[:, -1] == self.fail_on):
            raise RuntimeError("boom")
        n = len(x)
        mode_y = np.repeat(y[:, -1:, None], 3, axis=1) * np.ones((n, 3, HORIZON_STEPS))
        return Predictions(np.full((n, 3), 1 / 3), np.zeros((n, 3, HORIZON_STEPS)), mode_y, np.arange(HORIZON_STEPS))


def scene(values, track_markings=None) -> Scene:
    """A scene of tracks whose last y is the given value, so answers can be traced to their inputs;
    track_markings: per track, for tracks on different roads (else all on the model's road)."""
    y = np.repeat(np.asarray(values, dtype=float)[:, None], HISTORY_STEPS, axis=1)
    ids = tuple(str(i) for i in range(len(y)))
    markings = None if track_markings is None else tuple(track_markings)
    if markings is not None and all(m is markings[0] for m in markings):
        return Scene(ids, np.zeros_like(y), y, markings=markings[0])
    return Scene(ids, np.zeros_like(y), y, track_markings=markings)


def last_y(predictions: Predictions) -> list[float]:
    return predictions.mode_y[:, 0, 0].tolist()


async def submit_held(batcher: Batcher, predict: RecordingPredict, value: float) -> asyncio.Future:
    """Submits one track and returns once a worker is inside predict with it (held there while
    predict's gate is closed); the future gives its answer."""
    held = asyncio.ensure_future(batcher.submit(scene([value]), last_y))
    await asyncio.to_thread(predict.entered.wait, 5.0)
    return held


def test_a_large_submission_is_split_into_batches_and_comes_back_in_order(make_batcher):
    predict = RecordingPredict()
    batcher = make_batcher(predict, workers=2, max_batch_tracks=4)
    values = list(range(10))
    got = asyncio.run(batcher.submit(scene(values), last_y))
    assert got == values
    assert sorted(n for n, _ in predict.calls) == [2, 4, 4]


class SpreadPredict(RecordingPredict):
    """As RecordingPredict, with spreads that name their row too (sigma = last y + 1), and a pause
    inside each call so that the workers finish pieces of one split job at the same time."""

    def __call__(self, x, y, markings=None, neighbours=None) -> Predictions:
        base = super().__call__(x, y, markings, neighbours)
        time.sleep(0.002)
        sigma = np.repeat(y[:, -1:, None], 3, axis=1) * np.ones((len(x), 3, HORIZON_STEPS)) + 1.0
        return Predictions(base.probabilities, base.mode_x, base.mode_y, base.time_s, sigma_x=sigma, sigma_y=2 * sigma)


class _SlowAllocations:
    """numpy, except that making an array takes 2 ms: it widens the moment in which two workers
    could both find a job's spread arrays missing and each make its own."""

    def __getattr__(self, name):
        return getattr(np, name)

    def full_like(self, *args, **kwargs):
        time.sleep(0.002)
        return np.full_like(*args, **kwargs)

    def empty_like(self, *args, **kwargs):
        time.sleep(0.002)
        return np.empty_like(*args, **kwargs)


def test_the_spreads_of_a_split_submission_come_back_whole_and_in_order(make_batcher, monkeypatch):
    """Two workers answer pieces of one submission at once: every row's spreads arrive, none lost
    to the other worker (they share the arrays the first one to finish made)."""
    import app.batcher

    monkeypatch.setattr(app.batcher, "np", _SlowAllocations())
    batcher = make_batcher(SpreadPredict(), workers=2, max_batch_tracks=2)
    values = np.arange(40.0)

    def spreads(predictions: Predictions):
        return predictions.sigma_x[:, 0, 0].tolist(), predictions.sigma_y[:, 0, 0].tolist()

    async def many():
        return await asyncio.gather(*(batcher.submit(scene(values + 100 * k), spreads) for k in range(10)))

    for k, (sigma_x, sigma_y) in enumerate(asyncio.run(many())):
        np.testing.assert_array_equal(sigma_x, values + 100 * k + 1.0)
        np.testing.assert_array_equal(sigma_y, 2 * (values + 100 * k + 1.0))


def test_concurrent_submissions_share_a_batch_within_the_wait(make_batcher):
    predict = RecordingPredict()
    batcher = make_batcher(predict, workers=1, max_batch_tracks=8, max_wait_s=0.2)

    async def main():
        return await asyncio.gather(*(batcher.submit(scene([v]), last_y) for v in range(5)))

    assert asyncio.run(main()) == [[0.0], [1.0], [2.0], [3.0], [4.0]]
    assert [n for n, _ in predict.calls] == [5]


def test_tracks_on_different_roads_go_to_different_calls(make_batcher):
    predict = RecordingPredict()
    batcher = make_batcher(predict, workers=1, max_batch_tracks=8)
    road = np.array([0.0, 3.5, 7.0])
    got = asyncio.run(batcher.submit(scene([1, 2, 3], [None, road, None]), last_y))
    assert got == [1.0, 2.0, 3.0]
    assert sorted(predict.calls, key=str) == sorted([(2, None), (1, (0.0, 3.5, 7.0))], key=str)


def test_a_full_queue_refuses_at_once(make_batcher):
    gate = threading.Event()
    predict = RecordingPredict(gate)
    batcher = make_batcher(predict, workers=1, max_batch_tracks=1, queue_limit_tracks=2)

    async def main():
        first = await submit_held(batcher, predict, 0.0)
        queued = asyncio.ensure_future(batcher.submit(scene([1, 2]), last_y))
        await asyncio.sleep(0.01)
        assert batcher.queued_tracks == 2
        with pytest.raises(Overloaded) as refused:
            await batcher.submit(scene([3]), last_y)
        gate.set()
        return refused.value, await first, await queued

    refused, first, queued = asyncio.run(main())
    assert refused.headers() == {"Retry-After": "1"}
    assert (first, queued) == ([0.0], [1.0, 2.0])


def test_a_failing_batch_fails_its_submissions_only(make_batcher):
    batcher = make_batcher(RecordingPredict(fail_on=13.0), workers=1, max_batch_tracks=1)

    async def main():
        return await asyncio.gather(
            batcher.submit(scene([13]), last_y), batcher.submit(scene([14]), last_y), return_exceptions=True
        )

    bad, good = asyncio.run(main())
    assert isinstance(bad, RuntimeError) and good == [14.0]


def test_closing_refuses_what_is_still_queued(make_batcher):
    gate = threading.Event()
    predict = RecordingPredict(gate)
    batcher = make_batcher(predict, workers=1, max_batch_tracks=1)

    async def main():
        running = await submit_held(batcher, predict, 0.0)
        queued = asyncio.ensure_future(batcher.submit(scene([1]), last_y))
        await asyncio.sleep(0.01)
        closer = asyncio.get_running_loop().run_in_executor(None, batcher.close)
        await asyncio.sleep(0.05)
        gate.set()
        await closer
        return await asyncio.gather(running, queued, return_exceptions=True)

    running, queued = asyncio.run(main())
    assert running == [0.0]  # a batch already running finishes
    assert isinstance(queued, ShuttingDown)
    with pytest.raises(ShuttingDown):
        asyncio.run(batcher.submit(scene([2]), last_y))


class SlowPredict(RecordingPredict):
    """RecordingPredict that takes `seconds` per call, so the batcher measures a known drain rate."""

    def __init__(self, seconds: float, gate: threading.Event | None = None):
        super().__init__(gate)
        self.seconds = seconds

    def __call__(self, x, y, markings=None, neighbours=None) -> Predictions:
        result = super().__call__(x, y, markings, neighbours)
        time.sleep(self.seconds)
        return result


def test_work_that_would_wait_longer_than_the_bound_is_refused(make_batcher):
    # One worker, one track per batch, 50 ms a batch: about 20 tracks/s once measured.
    gate = threading.Event()
    predict = SlowPredict(0.05, gate)
    batcher = make_batcher(predict, workers=1, max_batch_tracks=1, max_queue_wait_s=0.12)

    async def main():
        gate.set()
        await batcher.submit(scene([0]), last_y)  # measures the rate
        assert batcher.refusal() is None  # nothing queued: never refused, whatever its size
        gate.clear()
        held = await submit_held(batcher, predict, 1.0)
        queued = asyncio.ensure_future(batcher.submit(scene([2, 3]), last_y))  # ~100 ms of work
        await asyncio.sleep(0.01)
        admitted = asyncio.ensure_future(batcher.submit(scene([4]), last_y))  # ahead: 2 tracks, 0.1 s
        await asyncio.sleep(0.01)
        assert 0.1 < batcher.expected_wait_s() < 0.2  # 3 tracks at ~20/s
        with pytest.raises(Overloaded) as refused:
            await batcher.submit(scene([5]), last_y)
        gate.set()
        return refused.value, await held, await queued, await admitted

    refused, *answers = asyncio.run(main())
    assert "max_queue_wait_ms" in refused.message and "3 tracks" in refused.message
    assert answers == [[1.0], [2.0, 3.0], [4.0]]


def test_without_a_measured_rate_only_the_track_limit_refuses(make_batcher):
    gate = threading.Event()
    predict = RecordingPredict(gate)
    batcher = make_batcher(predict, workers=1, max_batch_tracks=1, max_queue_wait_s=1e-9)

    async def main():
        first = await submit_held(batcher, predict, 0.0)
        second = asyncio.ensure_future(batcher.submit(scene([1]), last_y))
        await asyncio.sleep(0.01)
        reason = batcher.refusal()
        gate.set()
        return reason, await first, await second

    assert asyncio.run(main()) == (None, [0.0], [1.0])


def test_a_lone_small_submission_runs_on_the_callers_thread_while_the_batcher_is_idle(make_batcher):
    predict = RecordingPredict()
    batcher = make_batcher(predict, workers=1, max_batch_tracks=8, inline_max_tracks=2)
    road = np.array([0.0, 3.66, 7.32])

    async def main():
        return [
            await batcher.submit(scene([1, 2]), last_y, alone=True),  # inline
            await batcher.submit(scene([3], [road]), last_y, alone=True),  # inline, its own road
            await batcher.submit(scene([4]), last_y),  # not alone: a worker
            await batcher.submit(scene([5, 6, 7]), last_y, alone=True),  # over inline_max_tracks
            await batcher.submit(scene([8, 9], [road, None]), last_y, alone=True),  # two roads: two calls
        ]

    answers = asyncio.run(main())
    assert answers == [[1.0, 2.0], [3.0], [4.0], [5.0, 6.0, 7.0], [8.0, 9.0]]
    main_thread = threading.current_thread().name
    assert predict.threads[:2] == [main_thread, main_thread]
    assert main_thread not in predict.threads[2:] and len(predict.threads) == 6
    assert predict.calls[1] == (1, tuple(road))


def test_a_lone_submission_waits_its_turn_while_a_worker_is_busy(make_batcher):
    gate = threading.Event()
    predict = RecordingPredict(gate)
    batcher = make_batcher(predict, workers=1, max_batch_tracks=8, inline_max_tracks=4)

    async def main():
        running = await submit_held(batcher, predict, 0.0)
        lone = asyncio.ensure_future(batcher.submit(scene([1]), last_y, alone=True))
        await asyncio.sleep(0.01)
        assert batcher.queued_tracks == 1  # queued behind the running batch, not run beside it
        gate.set()
        return await running, await lone

    assert asyncio.run(main()) == ([0.0], [1.0])
    assert threading.current_thread().name not in predict.threads


def test_an_inline_failure_reaches_the_caller_and_a_closed_batcher_refuses_inline_too(make_batcher):
    batcher = make_batcher(RecordingPredict(fail_on=13.0), workers=1, inline_max_tracks=4)
    with pytest.raises(RuntimeError, match="boom"):
        asyncio.run(batcher.submit(scene([13]), last_y, alone=True))
    assert asyncio.run(batcher.submit(scene([14]), last_y, alone=True)) == [14.0]
    batcher.close()
    with pytest.raises(ShuttingDown):
        asyncio.run(batcher.submit(scene([15]), last_y, alone=True))
