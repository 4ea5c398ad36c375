"""The batcher's two lanes: stream frames before REST work, deadlines, and the host-wide hold."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest

from app.batcher import Batcher
from app.errors import FrameSkipped
from app.lanes import Deadline, Lane
from tests.service.test_batcher import RecordingPredict, last_y, scene, submit_held


class FakeHost:
    """HostStreams with a settable count of the other processes' stream tracks."""

    def __init__(self) -> None:
        self.elsewhere = 0
        self.published: list[int] = []

    def set_stream_tracks(self, tracks: int) -> None:
        self.published.append(tracks)

    def stream_tracks_elsewhere(self) -> int:
        return self.elsewhere


def skipped(t: float) -> FrameSkipped:
    return FrameSkipped(f"t: frame {t} s skipped", t=t, reason="deadline")


def test_stream_work_is_taken_before_rest_work_queued_earlier(make_batcher):
    gate = threading.Event()
    predict = RecordingPredict(gate=gate)
    batcher = make_batcher(predict, workers=1, max_batch_tracks=1)

    async def main() -> list[float]:
        held = await submit_held(batcher, predict, 0.0)  # the one worker is busy with this
        order: list[float] = []

        async def one(value: float, lane: Lane) -> None:
            order.extend(await batcher.submit(scene([value]), last_y, lane=lane))

        rest = [asyncio.ensure_future(one(v, Lane.REST)) for v in (1.0, 2.0)]
        await asyncio.sleep(0.05)  # both REST submissions queued first
        stream = asyncio.ensure_future(one(9.0, Lane.STREAM))
        await asyncio.sleep(0.05)
        gate.set()
        await asyncio.gather(held, stream, *rest)
        return order

    assert asyncio.run(main()) == [9.0, 1.0, 2.0]


def test_a_frame_that_cannot_make_its_deadline_is_answered_with_its_error(make_batcher):
    gate = threading.Event()
    predict = RecordingPredict(gate=gate)
    batcher = make_batcher(predict, workers=1, max_batch_tracks=1)

    async def main():
        held = await submit_held(batcher, predict, 0.0)
        late = asyncio.ensure_future(
            batcher.submit(
                scene([1.0, 2.0]),
                last_y,
                lane=Lane.STREAM,
                deadline=Deadline(time.monotonic() + 0.05, lambda: skipped(4.2)),
            )
        )
        on_time = asyncio.ensure_future(
            batcher.submit(
                scene([3.0]), last_y, lane=Lane.STREAM, deadline=Deadline(time.monotonic() + 60, lambda: skipped(4.3))
            )
        )
        await asyncio.sleep(0.2)  # past the first deadline while the worker is still held
        gate.set()
        return await held, await asyncio.gather(late, return_exceptions=True), await on_time

    held, (late,), on_time = asyncio.run(main())
    assert held == [0.0] and on_time == [3.0]
    assert isinstance(late, FrameSkipped) and late.t == 4.2 and late.reason == "deadline"
    assert late.body()["error"]["code"] == "frame_skipped"
    assert [n for n, _ in predict.calls] == [1, 1]  # the late frame's rows were never predicted
    assert batcher.queued_tracks == 0


def test_rest_work_waits_while_another_process_predicts_stream_frames(make_batcher):
    host = FakeHost()
    host.elsewhere = 200
    predict = RecordingPredict()
    batcher = make_batcher(predict, workers=1, host_streams=host)

    async def main():
        rest = asyncio.ensure_future(batcher.submit(scene([5.0]), last_y))
        await asyncio.sleep(0.2)
        held_back = not rest.done() and predict.calls == []
        host.elsewhere = 0  # the other process's frame is done
        return held_back, await asyncio.wait_for(rest, 5.0)

    held_back, answer = asyncio.run(main())
    assert held_back and answer == [5.0]


def test_stream_work_is_not_held_by_other_processes_and_is_published(make_batcher):
    host = FakeHost()
    host.elsewhere = 200
    batcher = make_batcher(RecordingPredict(), workers=1, host_streams=host)
    got = asyncio.run(asyncio.wait_for(batcher.submit(scene([1.0, 2.0]), last_y, lane=Lane.STREAM), 5.0))
    assert got == [1.0, 2.0]
    deadline = time.monotonic() + 5.0  # the worker publishes its batch's end just after answering
    while host.published[-1] != 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert host.published[0] == 2 and host.published[-1] == 0  # queued or running, then none


def test_a_lone_rest_request_is_not_inlined_while_another_process_predicts_a_frame(make_batcher):
    host = FakeHost()
    host.elsewhere = 16
    predict = RecordingPredict()
    batcher = make_batcher(predict, workers=1, inline_max_tracks=4, host_streams=host)

    async def main():
        rest = asyncio.ensure_future(batcher.submit(scene([5.0]), last_y, alone=True))
        await asyncio.sleep(0.1)
        waiting = not rest.done()
        host.elsewhere = 0
        return waiting, await asyncio.wait_for(rest, 5.0)

    waiting, answer = asyncio.run(main())
    assert waiting and answer == [5.0] and predict.threads == ["trajpred-infer-0"]


def test_rest_is_refused_for_the_stream_work_ahead_of_it_and_streams_are_not(make_batcher):
    gate = threading.Event()
    predict = RecordingPredict(gate=gate)
    batcher: Batcher = make_batcher(predict, workers=1, max_batch_tracks=1, max_queue_wait_s=0.05)

    async def main():
        batcher._worker_rate = 10.0  # tracks/s, as if measured: 3 queued tracks are 300 ms
        held = await submit_held(batcher, predict, 0.0)
        frame = asyncio.ensure_future(batcher.submit(scene([1.0, 2.0, 3.0]), last_y, lane=Lane.STREAM))
        await asyncio.sleep(0.05)
        rest_reason = batcher.refusal(1, Lane.REST)
        stream_reason = batcher.refusal(1, Lane.STREAM)
        gate.set()
        await asyncio.gather(held, frame)
        return rest_reason, stream_reason

    rest_reason, stream_reason = asyncio.run(main())
    assert rest_reason is not None and "3 tracks ahead of this rest work" in rest_reason
    assert stream_reason is not None and "stream work" in stream_reason  # the frame's own lane counts too


@pytest.mark.parametrize("lane", list(Lane))
def test_closing_refuses_what_either_lane_still_holds(make_batcher, lane):
    from app.errors import ShuttingDown

    gate = threading.Event()
    predict = RecordingPredict(gate=gate)
    batcher = make_batcher(predict, workers=1, max_batch_tracks=1)

    async def main():
        held = await submit_held(batcher, predict, 0.0)
        queued = asyncio.ensure_future(batcher.submit(scene([1.0]), last_y, lane=lane))
        await asyncio.sleep(0.05)
        closing = asyncio.ensure_future(asyncio.to_thread(batcher.close))
        await asyncio.sleep(0.05)
        gate.set()
        await closing
        return await held, await asyncio.gather(queued, return_exceptions=True)

    held, (queued,) = asyncio.run(main())
    assert held == [0.0] and isinstance(queued, ShuttingDown)


def test_rest_held_behind_frames_for_twice_the_wait_bound_is_refused(make_batcher):
    from app.errors import Overloaded

    host = FakeHost()
    host.elsewhere = 200  # another process predicts frames throughout
    batcher = make_batcher(RecordingPredict(), workers=1, max_queue_wait_s=0.05, host_streams=host)

    async def main():
        return await asyncio.gather(asyncio.wait_for(batcher.submit(scene([5.0]), last_y), 5.0), return_exceptions=True)

    started = time.monotonic()
    (refused,) = asyncio.run(main())
    assert isinstance(refused, Overloaded) and refused.retry_after_s == 1
    assert "served first" in refused.message and time.monotonic() - started < 2.0


def test_a_started_request_is_finished_however_long_its_later_pieces_wait(make_batcher):
    from tests.service.test_batcher import SlowPredict

    host = FakeHost()
    predict = SlowPredict(0.05, threading.Event())
    predict.gate.set()
    batcher = make_batcher(predict, workers=1, max_batch_tracks=1, max_queue_wait_s=0.01, host_streams=host)

    async def main():
        rest = asyncio.ensure_future(batcher.submit(scene([1.0, 2.0, 3.0, 4.0]), last_y))  # 4 x 50 ms
        await asyncio.sleep(0.02)
        frame = await batcher.submit(scene([9.0]), last_y, lane=Lane.STREAM)  # streams busy meanwhile
        return frame, await rest

    assert asyncio.run(main()) == ([9.0], [1.0, 2.0, 3.0, 4.0])
