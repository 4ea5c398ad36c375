"""The sensor: a playback's frames out to the service's WS /v1/stream on a clock, answers back in order.

Frames go out at DT_S / speed apart in wall time (speed 1: real time), each stamped with the
recording time of its step, whatever the wall clock did: the service's windows and track
time-outs count in frame time, so a pause is invisible to it. The page's controls (pause, step,
speed) move this clock; the answers are handed to `on_answer` in frame order.

The service answers one connection's frames in order: every message belongs to the oldest frame
not yet answered. Per-track errors (a track off the road, too many tracks) come before that
frame's answer; a frame-level error comes instead of it.

Backlog: a sensor does not wait for answers, but a replay faster than the service can follow would
only queue frames in the socket. At most MAX_IN_FLIGHT frames are unanswered at once; a frame that
had to wait for that is counted in `throttled`, and when sending falls behind the schedule by
more than CATCH_UP_S the schedule restarts from now (`rebased`) rather than bursting to catch up.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import websockets
from pydantic_core import from_json, to_json

from app.core.contract import DT_S
from replay.recording import FramePositions, Playback

MAX_IN_FLIGHT = 10
"""Unanswered frames allowed at once at a finite speed (1 s of frames at real time)."""

CATCH_UP_S = 0.5
"""Behind the schedule by more than this, s, the schedule restarts from now."""

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0, math.inf)
"""The speeds the page's menu offers (replay/page.py writes them into it); inf is "as fast as the
service answers" (one frame in flight). --speed and the page's controls take any speed > 0."""


@dataclass
class SentFrame:
    """One frame on its way: what was sent and when."""

    index: int  # position in the playback, 0-based
    positions: FramePositions
    sent_ms: float  # wall clock, ms since the epoch: the page compares it with its Date.now()
    slip_ms: float  # how much later than its schedule it went out, ms (0 when stepped)
    track_errors: list[dict] = field(default_factory=list)  # per-track errors of this frame


@dataclass
class Answered:
    """One frame and what the service said to it."""

    sent: SentFrame
    raw: bytes | None  # the answer message as received (StreamAnswer JSON); None if refused
    answer: dict | None  # the same, parsed
    error: dict | None  # the frame-level error that came instead of an answer
    answered_ms: float  # wall clock, ms since the epoch


def stream_url(service_url: str) -> str:
    """ws(s)://host:port/v1/stream of a service at http(s)://host:port."""
    base = service_url.rstrip("/")
    if base.startswith("https://"):
        return "wss://" + base.removeprefix("https://") + "/v1/stream"
    if base.startswith("http://"):
        return "ws://" + base.removeprefix("http://") + "/v1/stream"
    raise ValueError(f"--service must be an http:// or https:// URL, got {service_url!r}")


def frame_message(playback: Playback, positions: FramePositions, with_road: bool) -> bytes:
    """The StreamFrame of one frame: every vehicle in sight, to the millimetre."""
    keys = playback.keys
    xs = np.round(positions.x, 3).tolist()
    ys = np.round(positions.y, 3).tolist()
    tracks = [{"track_id": keys[k], "x": x, "y": y} for k, x, y in zip(positions.tracks.tolist(), xs, ys, strict=True)]
    message: dict = {"t": round(positions.frame * DT_S, 6), "tracks": tracks}
    if with_road:
        message["lane_markings"] = list(playback.road.markings)  # kept by the service for the connection
    return to_json(message)


def _is_track_error(error: dict) -> bool:
    """A per-track error names one track's field (tracks[3].x, tracks[3]); a duplicate id
    (tracks[3].track_id) refuses the whole frame."""
    where = error.get("field") or ""
    return where.startswith("tracks[") and not where.endswith(".track_id") and error.get("track_id") is not None


class StreamClosed(ConnectionError):
    """The service closed the stream, or refused it at the start."""


class Player:
    """Sends every frame of a playback once, on a clock the controls move; `run()` returns when
    the last frame is answered."""

    def __init__(
        self,
        playback: Playback,
        url: str,
        on_answer: Callable[[Answered], None],
        speed: float = 1.0,
        headers: dict[str, str] | None = None,
    ):
        if not speed > 0:
            raise ValueError(f"--speed must be > 0, got {speed}")
        self.playback = playback
        self.url = url
        self.on_answer = on_answer
        self.headers = headers or {}
        self.speed = speed
        self.paused = False
        self.next_index = 0  # next frame to send
        self.throttled = 0  # frames that waited for an answer before they could go
        self.rebased = 0  # times sending fell more than CATCH_UP_S behind and restarted the schedule
        self._steps = 0  # frames asked for by `step` while paused
        self._pending: deque[SentFrame] = deque()
        self._changed = asyncio.Event()
        self._origin: tuple[float, int] | None = None  # (loop time, frame index) the schedule counts from
        self.on_state: Callable[[], None] = lambda: None  # told after every control

    # Controls -----------------------------------------------------------------------------

    def pause(self) -> None:
        self.paused = True
        self._control()

    def play(self) -> None:
        self.paused = False
        self._origin = None
        self._control()

    def step(self) -> None:
        """One frame more, and stay paused."""
        self.paused = True
        self._steps += 1
        self._control()

    def set_speed(self, speed: float) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.speed = speed
        self._origin = None
        self._control()

    def _control(self) -> None:
        self._changed.set()
        self.on_state()

    @property
    def ended(self) -> bool:
        return self.next_index >= len(self.playback) and not self._pending

    def state(self) -> dict:
        """What the page shows of the clock."""
        return {
            "paused": self.paused,
            "speed": None if math.isinf(self.speed) else self.speed,  # None: as fast as answered
            "sent": self.next_index,
            "total": len(self.playback),
            "in_flight": len(self._pending),
            "ended": self.ended,
        }

    # The stream ---------------------------------------------------------------------------

    async def run(self) -> None:
        """Connects, sends every frame and hands every answer on; raises StreamClosed if the
        service closes the stream first."""
        try:
            async with websockets.connect(
                self.url,
                additional_headers=self.headers,
                compression=None,  # the service declines it anyway (app/cli_serve.py)
                max_size=None,  # a 1,000-track answer is over a megabyte
                open_timeout=10,
                close_timeout=2,  # at the end or on Ctrl-C, an overloaded service should not hold us up
            ) as ws:
                sender = asyncio.create_task(self._send(ws))
                receiver = asyncio.create_task(self._receive(ws))
                try:
                    # Whichever fails first (a closed stream, a bug in on_answer) ends the run:
                    # the other would otherwise wait for ever on a half of the conversation.
                    done, _ = await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_EXCEPTION)
                    for task in done:
                        task.result()
                    await receiver
                finally:
                    sender.cancel()
                    receiver.cancel()
        except websockets.ConnectionClosed as exc:
            raise StreamClosed(f"the service closed the stream ({exc})") from exc
        except (OSError, websockets.InvalidHandshake, TimeoutError) as exc:
            raise StreamClosed(f"cannot open {self.url}: {exc}") from exc
        self.on_state()

    async def _send(self, ws) -> None:
        loop = asyncio.get_running_loop()
        n = len(self.playback)
        waited = False
        while self.next_index < n:
            self._changed.clear()
            stepping = self.paused and self._steps > 0
            if self.paused and not stepping:
                await self._changed.wait()
                continue
            limit = 1 if math.isinf(self.speed) else MAX_IN_FLIGHT
            if len(self._pending) >= limit:
                if not waited and not math.isinf(self.speed):
                    self.throttled += 1
                waited = True
                await self._changed.wait()
                continue
            now = loop.time()
            slip_s = 0.0
            if not stepping and not math.isinf(self.speed):
                if self._origin is None:
                    self._origin = (now, self.next_index)
                due = self._origin[0] + (self.next_index - self._origin[1]) * DT_S / self.speed
                if due > now:
                    try:
                        await asyncio.wait_for(self._changed.wait(), due - now)
                    except TimeoutError:
                        pass
                    continue  # re-read the controls: they may have moved while waiting
                slip_s = now - due
                if slip_s > CATCH_UP_S:
                    self.rebased += 1
                    self._origin = (now, self.next_index)
            positions = self.playback.frame_at(self.next_index)
            message = frame_message(self.playback, positions, with_road=self.next_index == 0)
            frame = SentFrame(self.next_index, positions, time.time() * 1000.0, slip_s * 1000.0)
            self._pending.append(frame)
            await ws.send(message, text=True)
            self.next_index += 1
            waited = False
            if stepping:
                self._steps -= 1
                self.on_state()

    async def _receive(self, ws) -> None:
        n = len(self.playback)
        while not (self.next_index >= n and not self._pending):
            raw = await ws.recv(decode=False)
            # 0.7 MB for 200 vehicles, mostly numbers: without the string cache it parsed faster here.
            message = from_json(raw, cache_strings=False)
            if not self._pending:
                raise StreamClosed(f"the service sent a message for no frame: {raw[:300]!r}")
            head = self._pending[0]
            error = message.get("error")
            if error is not None and _is_track_error(error):
                head.track_errors.append(error)
                continue
            self._pending.popleft()
            now_ms = time.time() * 1000.0
            if error is not None:
                if error.get("code") == "model_not_ready":
                    raise StreamClosed(f"the service refused the stream: {error.get('message')}")
                self.on_answer(Answered(head, None, None, error, now_ms))
            else:
                self.on_answer(Answered(head, raw, message, None, now_ms))
            self._changed.set()  # room in flight for the sender
