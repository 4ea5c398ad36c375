"""Micro-batching across concurrent requests and streams, on worker threads.

Work waits in one bounded queue, counted in tracks. Each of N worker threads takes up to
`max_batch_tracks` tracks, waiting at most `max_wait_s` after the oldest one arrived for the
batch to fill (Triton's max queue delay), groups them by road (one `predict` call needs one set of
lane markings) and runs the predictor. What is submitted is a scene (app/scene.py); for a model
that sees the surrounding vehicles, a scene's surroundings are computed once, over the whole scene,
by the first worker that takes a piece of it, and each batch takes the rows of its pieces. ONNX
Runtime and numpy release the GIL while they compute, so two workers use both cores while the event
loop keeps serving.

A large request is split across batches (and so across workers); a small one shares a batch with
others. A small submission that is alone (its caller says so) while the batcher is idle runs on
the caller's thread instead, if `inline_max_tracks` allows: with nobody to batch with, the two
thread hand-offs (wake a worker, wake the event loop) are pure cost, about 0.3 ms of a 1.4 ms
one-track request measured here.

`submit` raises Overloaded at once when the queue is full, or when the work already queued would
keep a new submission waiting longer than `max_queue_wait_s`: a 503 now is more useful to a
driving stack than an answer that comes too late (BentoML does the same). The wait is estimated
from the drain rate the workers measured on their recent batches, so the bound holds on any
machine; the track limit stays as the hard bound on memory.

Two lanes, streams first. A stream frame is worth something only until the sensor's next one
(100 ms at 10 Hz), a REST answer a little longer; so work is queued in its lane (`Lane`) and a
worker always takes stream work before REST work. REST's wait counts the stream work ahead of it,
so REST is refused (503) while streams still get through. Across the host's server processes
(app/processes.py) each publishes its stream work queued or running (`HostStreams`), and a worker
holds its REST work back while another process has stream work: on two cores, a frame in one
process would otherwise share them with the other process's REST batches (measured: 71 of 100
frames late beside 16 REST clients, docs/PERFORMANCE.md). A stream frame may carry a `Deadline`:
a frame still queued once it has passed is answered with the deadline's error instead (a skipped
frame), so a frame never waits behind a growing backlog.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from app.core import contract
from app.errors import Overloaded, ServiceError, ShuttingDown
from app.lanes import Deadline, HostStreams, Lane
from app.metrics import Metrics
from app.predictor import Predictions
from app.render import PieceRenderer
from app.scene import Scene

logger = logging.getLogger("trajpred.batcher")

T = TypeVar("T")
PredictFn = Callable[[np.ndarray, np.ndarray, "np.ndarray | None", "np.ndarray | None"], Predictions]
"""Predictor.predict: x, y (B, HISTORY_STEPS) m, markings (M,) m or None, neighbours (B,
HISTORY_STEPS, N_SURROUNDING) or None -> Predictions of B."""
NeighboursFn = Callable[[Scene], "np.ndarray | None"]
"""Predictor.scene_neighbours: a scene -> (N, HISTORY_STEPS, N_SURROUNDING) surroundings of its N
predicted tracks."""

RATE_SMOOTHING = 0.2
"""Weight of the newest batch in the moving average of a worker's tracks/s."""

REST_WAIT_FACTOR = 2.0
"""Admitted REST work still waiting for a worker after this many times max_queue_wait_s is refused
(503): twice the bound at admission, so that work admitted just under it, whose wait the drain
rate underestimated a little, is still answered."""

HOLD_POLL_S = 0.002
"""How often a worker holding REST work back looks again at the other processes' stream work, s:
about one single-track inference, so REST loses little of a gap between frames."""


@dataclass(eq=False)
class _Job:
    """One submission: its scene, the outputs filled in piece by piece, and where to answer."""

    scene: Scene
    finish: Callable[[Predictions], Any]  # runs on the worker thread once every track is done
    loop: asyncio.AbstractEventLoop
    future: asyncio.Future
    remaining: int
    lane: Lane = Lane.REST
    deadline: Deadline | None = None  # applies until a worker takes its first piece (started)
    started: bool = False
    # finish is a PieceRenderer and the job's pieces are contiguous row ranges (one road): each
    # piece is rendered by the worker that predicted it, into pieces {first row: bytes}.
    by_piece: bool = False
    pieces: dict[int, bytes] = field(default_factory=dict)
    probabilities: np.ndarray = field(init=False)  # (N, 3)
    mode_x: np.ndarray = field(init=False)  # (N, 3, HORIZON_STEPS) m
    mode_y: np.ndarray = field(init=False)  # (N, 3, HORIZON_STEPS) m
    time_s: np.ndarray | None = None  # (HORIZON_STEPS,) s
    sigma_x: np.ndarray | None = None  # (N, 3, HORIZON_STEPS) m, once a batch brings spreads
    sigma_y: np.ndarray | None = None  # (N, 3, HORIZON_STEPS) m
    failed: bool = False
    # (N, HISTORY_STEPS, N_SURROUNDING) float32, set once by the first worker that needs it (under
    # neighbours_lock, its own: computing them must not hold up the batcher's lock, which the event
    # loop takes to submit), never changed after; None until then, or for a model without them.
    neighbours: np.ndarray | None = None
    neighbours_lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        n, k, h = len(self.scene), len(contract.INTENTIONS), contract.HORIZON_STEPS
        self.probabilities = np.empty((n, k))
        self.mode_x = np.empty((n, k, h))
        self.mode_y = np.empty((n, k, h))


@dataclass(eq=False)
class _Piece:
    """Rows of one job that share a road; the unit the queue holds (split to fit a batch)."""

    job: _Job
    rows: np.ndarray  # (k,) int row indices into the job
    road_key: bytes | None  # groups pieces of equal markings across jobs; None = model's road
    markings: np.ndarray | None  # (M,) m
    enqueued: float  # time.monotonic() s


class Batcher:
    """Bounded queue + worker threads around a thread-safe predict function."""

    def __init__(
        self,
        predict: PredictFn,
        *,
        neighbours: NeighboursFn | None = None,
        workers: int = 2,
        max_batch_tracks: int = 64,
        max_wait_s: float = 0.0,
        queue_limit_tracks: int = 4096,
        max_queue_wait_s: float | None = None,
        inline_max_tracks: int = 0,
        retry_after_s: int = 1,
        metrics: Metrics | None = None,
        host_streams: HostStreams | None = None,
    ):
        """host_streams: the host's stream work (app.processes.ProcessGroup) when this process is
        one of several; None: this process is alone, only its own streams come first."""
        self._predict = predict
        self._neighbours = neighbours  # None: the model sees no surroundings, none are computed
        self.workers = workers
        self.max_batch_tracks = max_batch_tracks
        self.max_wait_s = max_wait_s
        self.queue_limit_tracks = queue_limit_tracks
        self.max_queue_wait_s = max_queue_wait_s  # None: bounded by queue_limit_tracks only
        self.inline_max_tracks = inline_max_tracks  # 0: never on the caller's thread
        self.retry_after_s = retry_after_s
        self.metrics = metrics if metrics is not None else Metrics()
        self._host_streams = host_streams
        # Re-entrant (Condition's default RLock): a worker skipping a late frame under it calls _fail.
        self._cond = threading.Condition()  # guards everything below and every job's counters
        self._queues: tuple[deque[_Piece], ...] = tuple(deque() for _ in Lane)  # by Lane
        self._lane_queued = [0 for _ in Lane]  # tracks waiting in each lane
        self._stream_running = 0  # stream tracks in batches being predicted
        self._published_stream_tracks = 0  # what host_streams was last told
        self._closed = False
        self._threads: list[threading.Thread] = []
        # Tracks/s one worker gets through (inference and rendering), a moving average over its
        # batches; None until the first batch is done, and until then no wait is estimated.
        self._worker_rate: float | None = None
        self._busy_workers = 0  # workers between taking a batch and finishing it

    @property
    def queued_tracks(self) -> int:
        """Tracks waiting for a worker."""
        return self._queued

    @property
    def _queued(self) -> int:
        """Tracks in both lanes, not yet taken by a worker."""
        return sum(self._lane_queued)

    def expected_wait_s(self, lane: Lane = Lane.REST) -> float:
        """How long a new submission in `lane` would wait for the tracks ahead of it, s (0 before any
        batch is measured): REST waits for both lanes, a stream frame for the stream lane only."""
        rate = self._worker_rate
        return self._ahead(lane) / (rate * self.workers) if rate else 0.0

    def _ahead(self, lane: Lane) -> int:
        """Tracks queued that a new submission in `lane` would wait for."""
        return self._queued if lane == Lane.REST else self._lane_queued[Lane.STREAM]

    def refusal(self, n: int = 1, lane: Lane = Lane.REST) -> str | None:
        """Why a submission of n tracks in `lane` would be refused now, or None if it would be queued.

        Read without the lock from the event loop (app/admission.py), it is a hint; submit decides
        under the lock. The track limit holds for both lanes together (memory); the wait counts
        what is ahead in the lane, so REST is refused first."""
        if self._queued + n > self.queue_limit_tracks:
            return f"inference queue full ({self._queued} tracks waiting, limit {self.queue_limit_tracks})"
        ahead = self._ahead(lane)
        if self.max_queue_wait_s is not None and ahead:
            wait_s = self.expected_wait_s(lane)
            if wait_s > self.max_queue_wait_s:
                return (
                    f"inference queue holds {ahead} tracks ahead of this {lane.name.lower()} work, "
                    f"about {1000 * wait_s:.0f} ms of work, more than {1000 * self.max_queue_wait_s:.0f} ms "
                    "(max_queue_wait_ms)"
                )
        return None

    def start(self) -> None:
        """Starts the worker threads."""
        for i in range(self.workers):
            thread = threading.Thread(target=self._run, name=f"trajpred-infer-{i}", daemon=True)
            thread.start()
            self._threads.append(thread)

    def close(self, timeout_s: float = 10.0) -> None:
        """Refuses queued work (ShuttingDown), lets running batches finish, joins the workers."""
        with self._cond:
            self._closed = True
            pending = [piece for queue in self._queues for piece in queue]
            for lane in Lane:
                self._queues[lane].clear()
                self._lane_queued[lane] = 0
            self._queues_changed()
            self._cond.notify_all()
        for piece in pending:
            self._fail(piece.job, ShuttingDown("service is shutting down", retry_after_s=self.retry_after_s))
        for thread in self._threads:
            thread.join(timeout_s)

    async def submit(
        self,
        scene: Scene,
        finish: Callable[[Predictions], T],
        alone: bool = False,
        lane: Lane = Lane.REST,
        deadline: Deadline | None = None,
    ) -> T:
        """Predicts a scene's N tracks and returns finish(predictions), computed on a worker thread.

        scene: already validated (app/validation.py, app/stream.py); its context tracks cost the
        surroundings only and are not counted against the queue. alone: the caller has no other
        work on its way here (no other request in flight); then a submission of at most
        inline_max_tracks on one road, while nothing is queued or running, is computed on the
        caller's thread. lane: where it waits (streams are served first); deadline: raise its
        error rather than answer after it. Raises Overloaded if the queue cannot take N more
        tracks, ShuttingDown once closed.
        """
        n = len(scene)
        if n == 0:
            raise ValueError("submit needs at least one track")
        groups = _group_by_road(scene)
        if alone and self.may_run_inline(n) and len(groups) == 1 and self._idle():
            return self._run_inline(scene, finish)
        loop = asyncio.get_running_loop()
        future = loop.create_future()
        if lane == Lane.REST and deadline is None and self.max_queue_wait_s is not None:
            deadline = self._rest_deadline(time.monotonic() + REST_WAIT_FACTOR * self.max_queue_wait_s)
        job = _Job(scene=scene, finish=finish, loop=loop, future=future, remaining=n, lane=lane, deadline=deadline)
        job.by_piece = isinstance(finish, PieceRenderer) and len(groups) == 1
        now = time.monotonic()
        pieces = [
            _Piece(job=job, rows=rows, road_key=key, markings=m, enqueued=now) for key, (m, rows) in groups.items()
        ]
        with self._cond:
            if self._closed:
                raise ShuttingDown("service is shutting down", retry_after_s=self.retry_after_s)
            reason = self.refusal(n, lane)
            if reason is not None:
                raise Overloaded(reason, retry_after_s=self.retry_after_s)
            self._queues[lane].extend(pieces)
            self._lane_queued[lane] += n
            self._queues_changed()
            # One worker is enough: it wakes another itself if it leaves work in the queue (_take).
            # Waking all of them cost each single-track request a futile wake-up per idle worker.
            self._cond.notify()
        return await job.future

    def _rest_deadline(self, at_s: float) -> Deadline:
        """REST work waits at most REST_WAIT_FACTOR x max_queue_wait_s for a worker: admitted while
        the queue was short, it can still be held back behind the host's stream frames, and is then
        refused rather than answered seconds late (measured before this: REST p99 1.9 s beside 10
        streams)."""
        waited_ms = 1000 * REST_WAIT_FACTOR * (self.max_queue_wait_s or 0.0)

        def missed() -> ServiceError:
            return Overloaded(
                f"service overloaded: this request waited {waited_ms:.0f} ms ({REST_WAIT_FACTOR:g} x "
                "max_queue_wait_ms) for inference, behind stream frames, which are served first",
                retry_after_s=self.retry_after_s,
            )

        return Deadline(at_s, missed)

    def may_run_inline(self, n: int) -> bool:
        """Whether a submission of n tracks is small enough to run on its caller's thread."""
        return n <= self.inline_max_tracks

    def _idle(self) -> bool:
        """Open, nothing queued, no worker running a batch and no other process predicting a stream
        frame (closed: False, submit then refuses)."""
        with self._cond:
            return not self._closed and not self._queued and self._busy_workers == 0 and not self._held()

    def _held(self) -> bool:
        """Whether REST work waits for another process's stream frames (called under the lock)."""
        return self._host_streams is not None and self._host_streams.stream_tracks_elsewhere() > 0

    def _queues_changed(self) -> None:
        """Publishes what waits (under the lock, or updates could cross): the queue gauge, and the
        stream tracks queued or running to the host."""
        self.metrics.queue_tracks.set(self._queued)
        self._publish_stream_tracks()

    def _publish_stream_tracks(self) -> None:
        """Tells the host this process's stream tracks queued or running (under the lock)."""
        if self._host_streams is None:
            return
        tracks = self._lane_queued[Lane.STREAM] + self._stream_running
        if tracks != self._published_stream_tracks:
            self._host_streams.set_stream_tracks(tracks)
            self._published_stream_tracks = tracks

    def _run_inline(self, scene: Scene, finish: Callable[[Predictions], T]) -> T:
        """The worker's steps (surroundings, predict, then finish) on the caller's thread, with the
        same metrics. scene: on one road."""
        self.metrics.stage_seconds.labels("queue_wait").observe(0.0)
        self.metrics.batch_tracks.observe(len(scene))
        try:
            with self.metrics.stage("inference"):  # the surroundings are features: timed with the networks
                neighbours = self._neighbours(scene) if self._neighbours is not None else None
                markings = scene.markings if scene.track_markings is None else scene.track_markings[0]
                predictions = self._predict(scene.x, scene.y, markings, neighbours)
        except Exception:
            logger.exception("predict failed on a batch of %d tracks", len(scene))
            raise
        try:
            with self.metrics.stage("serialise"):
                return finish(predictions)
        except Exception:
            logger.exception("rendering predictions failed")
            raise

    # Worker side ---------------------------------------------------------------------------

    def _run(self) -> None:
        while (batch := self._take()) is not None:
            try:
                self._process(batch)
            except Exception as exc:  # a bug here must fail the requests, not kill the worker
                logger.exception("inference batch failed")
                for piece in batch:
                    self._fail(piece.job, exc)

    def _take(self) -> list[_Piece] | None:
        """Blocks until a batch is due, of one lane (streams first); None once closed."""
        with self._cond:
            while True:
                if self._closed:
                    return None
                self._expire_late_work()
                lane = self._lane_due()
                if lane is None:  # nothing, or REST work held back for another process's frames
                    self._cond.wait(HOLD_POLL_S if self._queued else None)
                    continue
                queue = self._queues[lane]
                if self._lane_queued[lane] >= self.max_batch_tracks:
                    break
                remaining_s = queue[0].enqueued + self.max_wait_s - time.monotonic()
                if remaining_s <= 0:
                    break
                self._cond.wait(remaining_s)
            batch, taken = [], 0
            while queue and taken < self.max_batch_tracks:
                piece = queue[0]
                piece.job.started = True  # its deadline no longer applies: what starts in time is answered
                room = self.max_batch_tracks - taken
                if len(piece.rows) > room:  # split: the rest stays first in line
                    batch.append(_Piece(piece.job, piece.rows[:room], piece.road_key, piece.markings, piece.enqueued))
                    piece.rows = piece.rows[room:]
                    taken += room
                    break
                batch.append(queue.popleft())
                taken += len(piece.rows)
            self._lane_queued[lane] -= taken
            if lane == Lane.STREAM:
                self._stream_running += taken
            self._busy_workers += 1
            self._queues_changed()
            if self._queued:
                self._cond.notify()  # let an idle worker take the rest in parallel
        return batch

    def _lane_due(self) -> Lane | None:
        """The lane to take a batch from now (under the lock): streams first; REST unless another
        process of the host is predicting stream frames; None if neither."""
        if self._queues[Lane.STREAM]:
            return Lane.STREAM
        if self._queues[Lane.REST] and not self._held():
            return Lane.REST
        return None

    def _expire_late_work(self) -> None:
        """Answers every queued job not yet started whose deadline has passed with the deadline's
        error, and drops its queued rows (under the lock): a stream frame is skipped, REST work held
        back behind the stream frames for longer than max_queue_wait_s is refused (503). A job
        whose first piece a worker took is not: a large request's later pieces wait for its
        earlier ones, by design.

        Only a deadline that has passed, not one an estimate says will be: a frame skipped is a
        frame whose batches never run, so an estimate too pessimistic once (the first, slower
        inference calls; a burst) would skip every later frame and never be measured again. Here a
        frame still waiting when its answer was due is dropped, which bounds what waits at one
        frame's budget, and a frame that started in time is answered, late or not."""
        now = time.monotonic()
        # REST's deadline is for waiting behind frames: with no stream work on the host, REST
        # waits as it did before lanes (bounded at admission by max_queue_wait_ms only).
        streams_busy = bool(self._lane_queued[Lane.STREAM] or self._stream_running or self._held())
        for lane in Lane if streams_busy else (Lane.STREAM,):
            queue = self._queues[lane]
            late = {
                p.job for p in queue if not p.job.started and p.job.deadline is not None and now > p.job.deadline.at_s
            }
            if not late:
                continue
            kept = [piece for piece in queue if piece.job not in late]
            dropped = sum(len(piece.rows) for piece in queue) - sum(len(piece.rows) for piece in kept)
            queue.clear()
            queue.extend(kept)
            self._lane_queued[lane] -= dropped
            self._queues_changed()
            for job in late:
                assert job.deadline is not None
                self._fail(job, job.deadline.missed())

    def _process(self, batch: list[_Piece]) -> None:
        started = time.monotonic()
        tracks = sum(len(piece.rows) for piece in batch)
        try:
            self._process_groups(batch, started)
        finally:
            with self._cond:
                self._busy_workers -= 1
                if batch[0].job.lane == Lane.STREAM:  # a batch is of one lane
                    self._stream_running -= tracks
                    self._publish_stream_tracks()
                    if self._queued:
                        self._cond.notify()  # REST work may have waited for this batch
        rate = tracks / max(time.monotonic() - started, 1e-6)
        with self._cond:
            self._worker_rate = _smoothed(self._worker_rate, rate)

    def _process_groups(self, batch: list[_Piece], started: float) -> None:
        groups: dict[bytes | None, list[_Piece]] = {}
        for piece in batch:
            self.metrics.stage_seconds.labels("queue_wait").observe(started - piece.enqueued)
            if not piece.job.failed:
                groups.setdefault(piece.road_key, []).append(piece)
        for pieces in groups.values():
            with self.metrics.stage("inference"):  # the surroundings are features: timed with the networks
                pieces, neighbours = self._with_neighbours(pieces)
                if not pieces:
                    continue
                x = np.concatenate([p.job.scene.x[p.rows] for p in pieces])
                y = np.concatenate([p.job.scene.y[p.rows] for p in pieces])
                self.metrics.batch_tracks.observe(len(x))
                try:
                    predictions = self._predict(x, y, pieces[0].markings, neighbours)
                except Exception as exc:
                    logger.exception("predict failed on a batch of %d tracks", len(x))
                    for p in pieces:
                        self._fail(p.job, exc)
                    continue
            offset = 0
            for p in pieces:
                rows, span = p.rows, slice(offset, offset + len(p.rows))
                offset += len(rows)
                job = p.job
                if job.by_piece:  # rendered now; the job's arrays are never needed
                    if not self._render_piece(job, rows, _rows_of(predictions, span)):
                        continue  # the job failed
                else:
                    self._gather(job, rows, predictions, span)
                with self._cond:
                    job.remaining -= len(rows)
                    done = job.remaining == 0 and not job.failed
                if done:
                    self._complete(job)

    def _gather(self, job: _Job, rows: np.ndarray, predictions: Predictions, span: slice) -> None:
        """Writes a batch's rows `span` into the job's arrays at `rows`, for finish to read once
        every row is in."""
        job.probabilities[rows] = predictions.probabilities[span]
        job.mode_x[rows] = predictions.mode_x[span]
        job.mode_y[rows] = predictions.mode_y[span]
        job.time_s = predictions.time_s
        if predictions.sigma_x is not None and predictions.sigma_y is not None:
            # Under the lock: two workers may finish pieces of one split job at once, and each
            # must write into the same arrays (made once, by whichever comes first).
            with self._cond:
                if job.sigma_x is None or job.sigma_y is None:
                    job.sigma_x, job.sigma_y = (np.full_like(job.mode_x, np.nan), np.full_like(job.mode_y, np.nan))
            job.sigma_x[rows] = predictions.sigma_x[span]
            job.sigma_y[rows] = predictions.sigma_y[span]

    def _with_neighbours(self, pieces: list[_Piece]) -> tuple[list[_Piece], np.ndarray | None]:
        """(the pieces still to predict, the rows of their jobs' surroundings stacked in piece order,
        or None for a model without them). A job whose surroundings cannot be computed fails alone.
        Its pieces are then dropped (the job answers with the error), the others predicted."""
        if self._neighbours is None:
            return pieces, None
        kept, rows = [], []
        for p in pieces:
            neighbours = self._job_neighbours(p.job)
            if p.job.failed:  # here, or meanwhile through another piece of it
                continue
            kept.append(p)
            rows.append(None if neighbours is None else neighbours[p.rows])
        if not rows or any(r is None for r in rows):
            return kept, None
        return kept, np.concatenate(rows)

    def _job_neighbours(self, job: _Job) -> np.ndarray | None:
        """The job's surroundings, computed once over its whole scene: a split job's pieces may reach
        two workers at once, and the second waits for the first's result rather than computing it
        again (on pieces, it would also miss the vehicles of the other pieces). None if the job
        failed, or if the function gave None (a model without surroundings). A failure fails the job
        before the lock is released, so that a piece waiting for it finds the job failed rather than
        trying again."""
        assert self._neighbours is not None
        if job.neighbours is not None:  # set once and never changed: no lock needed to read it
            return job.neighbours
        with job.neighbours_lock:
            if job.neighbours is None and not job.failed:
                try:
                    job.neighbours = self._neighbours(job.scene)
                except Exception as exc:
                    logger.exception("surroundings failed on a scene of %d tracks", len(job.scene))
                    self._fail(job, exc)
            return job.neighbours

    def _render_piece(self, job: _Job, rows: np.ndarray, predictions: Predictions) -> bool:
        """Renders a piece of a by_piece job (rows: contiguous); False if that failed the job."""
        assert isinstance(job.finish, PieceRenderer)
        try:
            with self.metrics.stage("serialise"):
                rendered = job.finish.rows(slice(int(rows[0]), int(rows[-1]) + 1), predictions)
        except Exception as exc:
            logger.exception("rendering predictions failed")
            self._fail(job, exc)
            return False
        with self._cond:
            job.pieces[int(rows[0])] = rendered
        return True

    def _complete(self, job: _Job) -> None:
        if job.by_piece:
            assert isinstance(job.finish, PieceRenderer)
            try:
                result = job.finish.whole([job.pieces[start] for start in sorted(job.pieces)])
            except Exception as exc:
                logger.exception("rendering predictions failed")
                self._fail(job, exc)
                return
            _resolve(job, result, None)
            return
        assert job.time_s is not None
        predictions = Predictions(
            job.probabilities, job.mode_x, job.mode_y, job.time_s, sigma_x=job.sigma_x, sigma_y=job.sigma_y
        )
        try:
            with self.metrics.stage("serialise"):
                result = job.finish(predictions)
        except Exception as exc:
            logger.exception("rendering predictions failed")
            self._fail(job, exc)
            return
        _resolve(job, result, None)

    def _fail(self, job: _Job, exc: BaseException) -> None:
        with self._cond:
            if job.failed:
                return
            job.failed = True
        _resolve(job, None, exc)


def _rows_of(predictions: Predictions, span: slice) -> Predictions:
    """The predictions of rows `span` of a batch."""
    return Predictions(
        predictions.probabilities[span],
        predictions.mode_x[span],
        predictions.mode_y[span],
        predictions.time_s,
        sigma_x=None if predictions.sigma_x is None else predictions.sigma_x[span],
        sigma_y=None if predictions.sigma_y is None else predictions.sigma_y[span],
    )


def _smoothed(average: float | None, value: float) -> float:
    """The moving average of tracks/s after one more batch (the first batch starts it)."""
    return value if average is None else average + RATE_SMOOTHING * (value - average)


def _group_by_road(scene: Scene) -> dict[bytes | None, tuple[np.ndarray | None, np.ndarray]]:
    """{road key: (markings, row indices)} of a scene's tracks; equal markings share a key, so that
    pieces of one road from different jobs (REST and stream alike) share a batch."""
    if scene.track_markings is None:
        m = scene.markings
        return {None if m is None else m.tobytes(): (m, np.arange(len(scene)))}
    groups: dict[bytes | None, tuple[np.ndarray | None, list[int]]] = {}
    for i, m in enumerate(scene.track_markings):
        key = None if m is None else m.tobytes()
        groups.setdefault(key, (m, []))[1].append(i)
    return {key: (m, np.asarray(rows)) for key, (m, rows) in groups.items()}


def _resolve(job: _Job, result: Any, exc: BaseException | None) -> None:
    """Hands the outcome to the job's event loop (futures are not thread-safe)."""
    try:
        job.loop.call_soon_threadsafe(_set_outcome, job.future, result, exc)
    except RuntimeError:
        pass  # the loop is closed: nobody is waiting any more


def _set_outcome(future: asyncio.Future, result: Any, exc: BaseException | None) -> None:
    if future.done():  # the waiting request was cancelled (client gone)
        return
    if exc is not None:
        future.set_exception(exc)
    else:
        future.set_result(result)
