"""A client of the service's WS /v1/stream for the node and the bag tool: frames out, replies back.

`submit(frame)` sends one frame and returns its reply: the answer, or the error that came instead
of it, with the per-track errors that came before it (docs/API.md: the service answers a
connection's frames in order, so every message belongs to the oldest frame not yet answered).
Frames may be in flight together; they leave in the order submit was called.

The connection is opened on the first frame and carries the road in it (world coordinates: the
service keeps it for the connection). It is reopened, road and all, when it drops, when its first
frame was refused (the road was never set), and when a frame's time does not follow the last one
(out_of_order: a bag played again, a simulation restarted), which only a new connection, with its
tracks warming up again, can take. While it cannot be opened, frames fail at once with StreamDown
for RETRY_S, rather than each waiting on a dead service.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from dataclasses import dataclass, field

import websockets
from pydantic_core import from_json, to_json

RETRY_S = 1.0
"""After a failed connect, frames fail at once for this long before the next attempt, s."""

OPEN_TIMEOUT_S = 5.0


class StreamDown(ConnectionError):
    """The frame could not be sent or its answer never came: no connection to the service."""


@dataclass
class Reply:
    """The service's reply to one frame."""

    answer: dict | None  # the StreamAnswer, or None if the frame was refused
    error: dict | None  # the frame-level error that came instead of the answer
    track_errors: list[dict] = field(default_factory=list)  # per-track errors, before the answer


@dataclass
class _Pending:
    future: asyncio.Future
    first: bool  # the connection's first frame: it carried the road
    track_errors: list[dict] = field(default_factory=list)


def stream_url(service_url: str) -> str:
    """ws(s)://host:port/v1/stream of a service at http(s)://host:port."""
    base = service_url.rstrip("/")
    for http, ws in (("https://", "wss://"), ("http://", "ws://")):
        if base.startswith(http):
            return ws + base.removeprefix(http) + "/v1/stream"
    raise ValueError(f"the service must be an http:// or https:// URL, got {service_url!r}")


def is_track_error(error: dict) -> bool:
    """A per-track error names one track's field (tracks[3].x, tracks[3]); a duplicate id
    (tracks[3].track_id) refuses the whole frame."""
    where = error.get("field") or ""
    return where.startswith("tracks[") and not where.endswith(".track_id") and error.get("track_id") is not None


class StreamClient:
    """One stream connection to the service at a time, for frames on one road."""

    def __init__(self, service_url: str, road: dict, api_key: str | None = None, every_frame: bool = False):
        """every_frame: ask the service to predict every frame however late (an offline replay,
        which sends ahead of the answers); a live sensor's node leaves it off, so that a frame the
        service cannot answer in time is skipped (docs/API.md, "Streams first"). Answers are
        compact (each mode once, no `trajectory` copy of the first): the node reads the modes only,
        and a 100-vehicle answer is a fifth fewer bytes to render, send and parse."""
        self.url = stream_url(service_url) + "?compact=true" + ("&every_frame=true" if every_frame else "")
        self.road = road
        self.headers = {"X-API-Key": api_key} if api_key else {}
        self.connects = 0  # connections opened
        self.last_failure = ""  # why the last connect failed or the connection closed
        self._ws = None
        self._receiver: asyncio.Task | None = None
        self._pending: deque[_Pending] = deque()
        self._lock = asyncio.Lock()
        self._first = True
        self._retry_at = 0.0

    @property
    def in_flight(self) -> int:
        """Frames sent and not answered yet."""
        return len(self._pending)

    async def submit(self, frame: dict) -> Reply:
        """Sends frame (a StreamFrame dict without road) and waits for its reply; StreamDown if
        there is no connection, or it closes before the reply."""
        loop = asyncio.get_running_loop()
        async with self._lock:  # frames leave in submit order
            ws = await self._connection()
            pending = _Pending(loop.create_future(), self._first)
            message = {**frame, "road": self.road} if self._first else frame
            self._pending.append(pending)
            self._first = False
            try:
                await ws.send(to_json(message), text=True)
            except websockets.ConnectionClosed as exc:
                await self._lost(ws, f"the service closed the stream ({exc})")
        return await pending.future

    async def close(self) -> None:
        if self._ws is not None:
            await self._ws.close()
        if self._receiver is not None:
            await asyncio.gather(self._receiver, return_exceptions=True)

    async def _connection(self):
        if self._ws is not None:
            return self._ws
        if time.monotonic() < self._retry_at:
            raise StreamDown(f"no stream to {self.url}: {self.last_failure}")
        try:
            self._ws = await websockets.connect(
                self.url,
                additional_headers=self.headers,
                compression=None,  # the service declines it anyway
                max_size=None,  # a 100-vehicle answer is about half a megabyte
                open_timeout=OPEN_TIMEOUT_S,
                close_timeout=1,
            )
        except (OSError, websockets.InvalidHandshake, TimeoutError) as exc:
            self.last_failure = f"cannot open it ({exc})"
            self._retry_at = time.monotonic() + RETRY_S
            raise StreamDown(f"no stream to {self.url}: {self.last_failure}") from exc
        self.connects += 1
        self._first = True
        self._receiver = asyncio.create_task(self._receive(self._ws))
        return self._ws

    async def _receive(self, ws) -> None:
        try:
            async for raw in ws:
                message = from_json(raw, cache_strings=False)
                if not self._pending:
                    raise StreamDown(f"the service sent a message for no frame: {str(raw)[:200]}")
                head = self._pending[0]
                error = message.get("error")
                if error is not None and is_track_error(error):
                    head.track_errors.append(error)
                    continue
                self._pending.popleft()
                if not head.future.done():
                    head.future.set_result(Reply(None if error else message, error, head.track_errors))
                if error is not None and (head.first or error.get("code") == "out_of_order"):
                    # The road was never set, or the connection's clock cannot go on: start again.
                    await self._lost(ws, f"frame refused ({error.get('code')}): {error.get('message')}")
                    return
        except websockets.ConnectionClosed as exc:
            await self._lost(ws, f"the service closed the stream ({exc})")
            return
        except (StreamDown, ValueError) as exc:
            await self._lost(ws, str(exc))
            return
        await self._lost(ws, "the service closed the stream")

    async def _lost(self, ws, why: str) -> None:
        """ws is gone: its frames in flight fail, and the next frame opens a new connection."""
        if self._ws is ws:  # else an older connection, whose frames have failed already
            self.last_failure = why
            self._fail_pending(why)
            self._ws = None
        await ws.close()

    def _fail_pending(self, why: str) -> None:
        while self._pending:
            pending = self._pending.popleft()
            if not pending.future.done():
                pending.future.set_exception(StreamDown(why))
