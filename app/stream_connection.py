"""One WS /v1/stream connection's message loop: read ahead, answer in order, skip what is stale.

The route (app/service.py) accepts the connection and builds its StreamSession; this loop then
reads the client's messages on a task of their own, so that a frame arriving while the previous
one is being predicted is seen at once. Each message is answered in arrival order; one behind
which a newer message is already waiting is handled as `newer_waiting` (taken into the histories,
answered frame_skipped, not predicted: app/stream.py). So a client sending faster than it is
served costs one inference per answer it can use, and what waits is bounded by INBOX_MESSAGES (the
reader stops reading beyond it, and TCP pushes back on the client).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass

from fastapi import WebSocket

from app.metrics import Metrics
from app.stream import StreamSession

INBOX_MESSAGES = 4
"""Messages read ahead of the one being answered, at most."""


@dataclass(frozen=True)
class _Received:
    payload: str | bytes
    at_s: float  # time.monotonic() s


async def serve_connection(websocket: WebSocket, session: StreamSession, metrics: Metrics) -> None:
    """Answers the connection's messages until the client disconnects (or the reader fails)."""
    inbox: asyncio.Queue[_Received | None] = asyncio.Queue(maxsize=INBOX_MESSAGES)
    reader = asyncio.create_task(_read(websocket, inbox))
    counted_tracks = 0
    try:
        while (received := await inbox.get()) is not None:
            replies, outcome = await session.handle(received.payload, received.at_s, newer_waiting=not inbox.empty())
            for reply in replies:
                await websocket.send_text(reply.decode())
            metrics.stream_messages.labels(outcome).inc()
            metrics.stream_tracks.inc(session.state.track_count - counted_tracks)
            counted_tracks = session.state.track_count
    finally:
        reader.cancel()
        await asyncio.gather(reader, return_exceptions=True)
        metrics.stream_tracks.dec(counted_tracks)


async def _read(websocket: WebSocket, inbox: asyncio.Queue[_Received | None]) -> None:
    """Puts every client message in the inbox, stamped with its arrival; None once disconnected."""
    try:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                break
            text = message.get("text")
            payload = text if text is not None else message.get("bytes") or b""
            await inbox.put(_Received(payload, time.monotonic()))
    except Exception:  # noqa: BLE001 - whatever ends the reading (a disconnect: WebSocketDisconnect) ends the loop
        pass
    # Not in a finally: cancelled (the loop ended first), nobody waits for it, and a full inbox
    # would block it. Here the loop is alive and drains the inbox, so put may wait for room.
    await inbox.put(None)
