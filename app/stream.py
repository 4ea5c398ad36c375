"""Per-connection state of WS /v1/stream, and the frame-by-frame protocol on top of it.

No web framework here: the route hands each raw message to `StreamSession.handle` and sends back
what it returns. The state keeps, per track, the samples of the last HISTORY_STEPS steps with
their frame times, when the track was last seen, and the road (lane markings) once a client sent
one. A connection whose first frame carries a `road` (world coordinates, app/world.py) keeps it:
each sample is placed in that road's frame as it arrives, the windows are kept and resampled in
the road frame, and the predictions go back to the world for every answer.

Why resample: the networks expect positions exactly DT_S apart. Frames carry the sensor's own time,
which jitters, may skip a frame when a detection drops out, or may come faster than 10 Hz. The
window is therefore read off the samples by linear interpolation at
t_last - (HISTORY_STEPS - 1 - k) * DT_S; with frames exactly DT_S apart this returns the samples
themselves. A track's samples span L of those steps (counting a step as seen when it lies at most
half a step before the track's first sample, L at most HISTORY_STEPS): its window is its last L
steps, NaN before. It is predicted once L reaches the served model's shortest history
(contract.min_history_steps): from its 10th frame at 10 Hz for a model that takes short
histories, from its 50th for any other (whose windows are then always whole); until then it is
`warming_up`.

Each frame's tracks are one scene (app/scene.py), a sensor frame: the vehicles the sensor sees, so
that a track alone in it is alone on the road. The ready ones are predicted, and for a model that
sees the surrounding vehicles the ones still warming up are its context from their first frame on,
read off the same grid (NaN before their first sample, by the same rule). Tracks not in the frame
are not in its scene: a vehicle missed by the sensor is a missing neighbour.

A frame is worth something only until the sensor's next one. Every frame is taken into the tracks'
histories, but only one that can still be answered in time is predicted: a frame behind which a
newer one of the same connection is already waiting is answered `frame_skipped` (reason
`superseded`) without inference, and one whose inference has not started within `deadline_s` of its
arrival is answered `frame_skipped` (reason `deadline`) by the batcher (app/batcher.py). So a
client that sends faster than it is served gets its newest frames predicted, never a backlog.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np
from pydantic_core import to_json

from app.core import road
from app.core.contract import DT_S, HISTORY_STEPS
from app.errors import FrameSkipped, InvalidInput, OutOfOrder, PayloadTooLarge, ServiceError, TooManyTracks
from app.lanes import Deadline
from app.render import StreamAnswerRenderer
from app.scene import Scene
from app.schemas import StreamFrame
from app.validation import check_markings, parse_stream_frame
from app.world import WorldRoad, check_road, predictions_to_world, samples_to_road

logger = logging.getLogger("trajpred.stream")

MAX_SAMPLES_PER_TRACK = 8 * HISTORY_STEPS
"""Memory bound per track. Up to 80 Hz frames still cover a whole window; faster clients lose the
oldest samples, so that their windows are shorter: a model that takes short histories predicts from
what is kept, any other keeps such tracks warming up (they should send at 10 Hz)."""


@dataclass(eq=False)
class _Track:
    t: deque[float] = field(default_factory=lambda: deque(maxlen=MAX_SAMPLES_PER_TRACK))  # s
    x: deque[float] = field(default_factory=lambda: deque(maxlen=MAX_SAMPLES_PER_TRACK))  # m
    y: deque[float] = field(default_factory=lambda: deque(maxlen=MAX_SAMPLES_PER_TRACK))  # m

    def add(self, t: float, x: float, y: float, window_s: float) -> None:
        self.t.append(t)
        self.x.append(x)
        self.y.append(y)
        # Keep one sample at or before the window's start, so the oldest step is interpolated
        # between two samples rather than extrapolated.
        start = t - window_s
        while len(self.t) >= 2 and self.t[1] <= start:
            self.t.popleft()
            self.x.popleft()
            self.y.popleft()

    @property
    def last_seen(self) -> float:
        return self.t[-1]


@dataclass(frozen=True)
class FrameUpdate:
    """What one accepted frame changed, and what to predict."""

    t: float  # s, the frame's time
    ready: list[str]  # ids of this frame's tracks seen for the model's shortest history, in frame order
    x: np.ndarray  # (R, HISTORY_STEPS) m, their resampled windows, oldest first, NaN before each one's first step
    y: np.ndarray  # (R, HISTORY_STEPS) m
    history_steps: np.ndarray  # (R,) int, the steps of each ready window that are seen (its last ones)
    warming_up: list[str]  # ids of this frame's tracks seen for less
    rejected: list[ServiceError]  # per-track problems; those tracks were left out of the frame
    dropped: list[str]  # tracks dropped for not being seen for longer than the timeout
    # With context only (StreamState's with_context), else (0, HISTORY_STEPS): the warming-up
    # tracks' samples on the same grid, in warming_up order, NaN before each track's first sample.
    context_x: np.ndarray  # (W, HISTORY_STEPS) m
    context_y: np.ndarray  # (W, HISTORY_STEPS) m


class StreamState:
    """Windows of every track one connection follows; `apply` one frame at a time."""

    def __init__(
        self,
        default_markings: np.ndarray,
        max_tracks: int,
        track_timeout_s: float,
        steps: int = HISTORY_STEPS,
        dt_s: float = DT_S,
        with_context: bool = False,
        min_steps: int | None = None,
    ):
        """with_context: read the warming-up tracks' grids too (FrameUpdate.context_x, context_y),
        for a model that sees the surrounding vehicles; any other is spared the interpolation.
        min_steps: the steps a track's samples must span before it is predicted, the served model's
        contract.min_history_steps; None: the whole window (`steps`)."""
        self.default_markings = default_markings  # (M,) m, the model's road
        self.with_context = with_context
        self.road: np.ndarray | None = None  # (M,) m once the client sent lane markings
        self.world: WorldRoad | None = None  # the road in world coordinates, once the first frame set it
        self.max_tracks = max_tracks
        self.track_timeout_s = track_timeout_s
        self.steps = steps
        self.dt_s = dt_s
        self.min_steps = steps if min_steps is None else min_steps
        if not 1 <= self.min_steps <= steps:
            raise ValueError(f"min_steps must lie in [1, {steps}], got {self.min_steps}")
        self.last_t: float | None = None
        self._tracks: dict[str, _Track] = {}
        self._offsets = dt_s * np.arange(-(steps - 1), 1)  # (steps,) s, window times relative to the last

    @property
    def track_count(self) -> int:
        return len(self._tracks)

    @property
    def markings(self) -> np.ndarray:
        """(M,) m, the road in use: the client's once sent, else the model's."""
        return self.default_markings if self.road is None else self.road

    def apply(self, frame: StreamFrame) -> FrameUpdate:
        """Takes one frame in. Frame-level problems (time not later than the last, bad lane
        markings, duplicate ids) raise and leave the state untouched; per-track problems (off the
        road, too many tracks) leave only that track out and are returned in `rejected`."""
        if self.last_t is not None and not frame.t > self.last_t:
            raise OutOfOrder(
                f"t: frame time {frame.t} s is not later than the previous frame's {self.last_t} s",
                field="t",
            )
        new_road, new_world = self.road, self.world
        if frame.road is not None:
            new_world = self._world_road(frame)
            new_road = new_world.markings
        if frame.lane_markings is not None:
            if new_world is not None:
                raise InvalidInput(
                    "lane_markings: not on a connection with a road; its lane markings are road.lane_markings",
                    field="lane_markings",
                )
            new_road = check_markings(frame.lane_markings, "lane_markings")
        seen: dict[str, int] = {}
        for i, track in enumerate(frame.tracks):
            if track.track_id in seen:
                raise InvalidInput(
                    f"tracks[{i}].track_id: duplicate track_id {track.track_id!r} in one frame",
                    field=f"tracks[{i}].track_id",
                    track_id=track.track_id,
                )
            seen[track.track_id] = i

        # Accepted: from here on the frame changes the state.
        self.last_t, self.road, self.world = frame.t, new_road, new_world
        markings = self.markings
        dropped = [tid for tid, tr in self._tracks.items() if frame.t - tr.last_seen > self.track_timeout_s]
        for tid in dropped:
            del self._tracks[tid]

        window_s = (self.steps - 1) * self.dt_s
        ready: list[str] = []
        windows_x: list[np.ndarray] = []
        windows_y: list[np.ndarray] = []
        seen_steps: list[int] = []
        warming_up: list[str] = []
        context_x: list[np.ndarray] = []
        context_y: list[np.ndarray] = []
        rejected: list[ServiceError] = []
        # One vectorised check for the whole frame; check_on_road only words the reason.
        xs = np.fromiter((sample.x for sample in frame.tracks), np.float64, len(frame.tracks))
        if self.world is not None:  # world positions into the road's frame, refusals worded
            ys = np.fromiter((sample.y for sample in frame.tracks), np.float64, len(frame.tracks))
            lateral, longitudinal, reasons = samples_to_road(self.world, xs, ys, markings)
            positions = list(zip(lateral.tolist(), longitudinal.tolist(), strict=True))
            outside = [i in reasons for i in range(len(frame.tracks))]
        else:
            outside = road.off_road(xs, markings).tolist()
        for i, sample in enumerate(frame.tracks):
            tid = sample.track_id
            if outside[i] and self.world is not None:
                where = f"tracks[{i}]"
                message = f"{where}: ({sample.x:.2f}, {sample.y:.2f}) m {reasons[i]}"
                rejected.append(InvalidInput(message, field=where, track_id=tid))
                continue
            if outside[i]:
                try:
                    road.check_on_road(np.asarray(sample.x), markings)  # raises, naming the position
                except road.RoadGeometryError as exc:
                    rejected.append(InvalidInput(f"tracks[{i}].x: {exc}", field=f"tracks[{i}].x", track_id=tid))
                continue
            track = self._tracks.get(tid)
            if track is None:
                if len(self._tracks) >= self.max_tracks:
                    rejected.append(
                        TooManyTracks(
                            f"tracks[{i}]: this connection already follows {self.max_tracks} tracks "
                            f"(max_tracks_per_stream); track {tid!r} is ignored until others are dropped",
                            field=f"tracks[{i}]",
                            track_id=tid,
                        )
                    )
                    continue
                track = self._tracks[tid] = _Track()
            track.add(frame.t, *(positions[i] if self.world is not None else (sample.x, sample.y)), window_s)
            # Grid steps seen: those at most half a step before the first sample (the newest always).
            seen = min(self.steps, int((track.last_seen - track.t[0]) / self.dt_s + 0.5) + 1)
            is_ready = seen >= self.min_steps
            if is_ready or self.with_context:
                times = frame.t + self._offsets
                # Arrays first: np.interp converts a deque itself, four times slower.
                n = len(track.t)
                sample_t = np.fromiter(track.t, np.float64, n)
                grid_x = np.interp(times, sample_t, np.fromiter(track.x, np.float64, n))
                grid_y = np.interp(times, sample_t, np.fromiter(track.y, np.float64, n))
                if seen < self.steps:  # not seen yet before them (np.interp would hold the first value there)
                    grid_x[: self.steps - seen] = np.nan
                    grid_y[: self.steps - seen] = np.nan
            if is_ready:
                ready.append(tid)
                windows_x.append(grid_x)
                windows_y.append(grid_y)
                seen_steps.append(seen)
            else:
                warming_up.append(tid)
                if self.with_context:
                    context_x.append(grid_x)
                    context_y.append(grid_y)

        empty = np.empty((0, self.steps))
        return FrameUpdate(
            t=frame.t,
            ready=ready,
            x=np.array(windows_x) if ready else empty,
            y=np.array(windows_y) if ready else empty,
            history_steps=np.array(seen_steps, dtype=np.int64),
            warming_up=warming_up,
            rejected=rejected,
            dropped=dropped,
            context_x=np.array(context_x) if context_x else empty,
            context_y=np.array(context_y) if context_y else empty,
        )

    def _world_road(self, frame: StreamFrame) -> WorldRoad:
        """The road a frame carries, checked: set by the connection's first frame, then fixed."""
        assert frame.road is not None
        if self.world is not None:
            if frame.road == self.world.given:  # the same road again: nothing changes
                return self.world
            raise InvalidInput(
                "road: this connection's road was set by its first frame and cannot change; "
                "open another connection for another road",
                field="road",
            )
        if self.last_t is not None:
            raise InvalidInput(
                "road: a road is set by a connection's first frame; this connection's positions are road-aligned",
                field="road",
            )
        return check_road(frame.road, self.default_markings)


Submit = Callable[..., Awaitable[bytes]]
"""Batcher.submit in the stream lane: (a frame's scene, finish, deadline=Deadline | None) -> finish's result."""


class StreamSession:
    """One connection's protocol: every message gets its frame answer, or one error if the whole
    frame was refused or skipped; per-track errors come first, each as its own error message.

    deadline_s: how long after its arrival a frame's answer is still worth computing, s (None: no
    deadline); skip_superseded: a frame behind which a newer one waits is skipped (off for a client
    replaying a recording, which wants every frame); compact: answer with CompactStreamAnswer
    (app/render.py)."""

    def __init__(
        self,
        state: StreamState,
        submit: Submit,
        max_message_bytes: int,
        deadline_s: float | None = None,
        compact: bool = False,
        skip_superseded: bool = True,
    ):
        self.state = state
        self.skip_superseded = skip_superseded
        self.submit = submit
        self.max_message_bytes = max_message_bytes
        self.deadline_s = deadline_s
        self.compact = compact

    async def handle(
        self, message: str | bytes, received_s: float | None = None, newer_waiting: bool = False
    ) -> tuple[list[bytes], str]:
        """Answers one client message: (messages to send in order, outcome for the metrics).

        received_s: time.monotonic() s when the message arrived (the deadline counts from it; None:
        now); newer_waiting: another message of this connection has arrived since, so this frame
        is taken into the histories but not predicted."""
        received_s = time.monotonic() if received_s is None else received_s
        try:
            size = len(message) if isinstance(message, bytes) else len(message.encode("utf-8"))
            if size > self.max_message_bytes:
                raise PayloadTooLarge(f"message of {size} bytes, at most {self.max_message_bytes}")
            frame = parse_stream_frame(message)
            update = self.state.apply(frame)
            errors = [_error_json(e) for e in update.rejected]
            compact = self.compact
            if not update.ready:
                empty = StreamAnswerRenderer(
                    update.t, [], update.history_steps, update.warming_up, compact=compact
                ).whole([])
                return errors + [empty], "ok"
            ready, steps, warming_up, t = update.ready, update.history_steps, update.warming_up, update.t
            if newer_waiting and self.skip_superseded:
                skipped = FrameSkipped(
                    f"t: frame {t} s was not predicted: a newer frame of this stream had already arrived (the "
                    "service is behind the sensor); its positions are in the tracks' histories",
                    t=t,
                    reason="superseded",
                )
                return errors + [_error_json(skipped)], skipped.code

            world = self.state.world  # predicted in its road frame, answered in the world's
            to_world = None if world is None else partial(predictions_to_world, world)
            finish = StreamAnswerRenderer(t, ready, steps, warming_up, convert=to_world, compact=compact)

            scene = Scene(
                track_ids=tuple(ready),
                x=update.x,
                y=update.y,
                markings=self.state.road,  # None: the model's road, batched with REST tracks
                context_x=update.context_x,
                context_y=update.context_y,
                road=world,
                sensor_frame=True,  # every vehicle the sensor sees: one alone is alone on the road
            )
            try:
                answer = await self.submit(scene, finish, deadline=self._deadline(t, received_s))
            except FrameSkipped as exc:  # the per-track errors still go first
                return errors + [_error_json(exc)], exc.code
            return errors + [answer], "ok"
        except ServiceError as exc:
            return [_error_json(exc)], exc.code
        except Exception:
            # A bug or a failed batch: answer this frame with an error, keep the connection.
            logger.exception("stream frame failed")
            return [_error_json(ServiceError("internal error"))], ServiceError.code

    def _deadline(self, t: float, received_s: float) -> Deadline | None:
        """Frame t's deadline, deadline_s after its arrival, or None without one."""
        budget_s = self.deadline_s
        if budget_s is None:
            return None

        def missed() -> ServiceError:
            return FrameSkipped(
                f"t: frame {t} s was not predicted: its inference had not started within {1000 * budget_s:.0f} ms "
                "of its arrival (stream_deadline_ms; the service is busy); its positions are in the tracks' histories",
                t=t,
                reason="deadline",
            )

        return Deadline(received_s + budget_s, missed)


def _error_json(exc: ServiceError) -> bytes:
    return to_json(exc.body())
