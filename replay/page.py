"""The local web server of a replay: the page's files, its WebSocket and /stats.

    GET /            replay/static/index.html (plain HTML, CSS and JS: no build step, no CDN),
                     its speed menu filled in from replay.player.SPEEDS
    GET /static/...  the page's other files
    GET /stats       what the replay measured (replay/stats.py) and the score, as JSON
    WS  /ws          to the page: a "hello" (and the latest frame, for a page that joins late),
                     then one "frame" per answered frame and a "state"
                     after every control; from the page: controls and lag reports

Every page gets every frame while it keeps up; one that does not keeps only its newest
PAGE_QUEUE_FRAMES (the others are counted as dropped), so a slow tab cannot make the replay lag.
"""

from __future__ import annotations

import asyncio
import html
import json
import logging
import math
from collections import deque
from collections.abc import Callable
from pathlib import Path

from starlette.applications import Starlette
from starlette.responses import HTMLResponse, JSONResponse
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from replay.player import SPEEDS
from replay.stats import ReplayStats

logger = logging.getLogger("trajpred.replay")

STATIC_DIR = Path(__file__).with_name("static")

PAGE_QUEUE_FRAMES = 3
"""Frames kept for a page that is behind; older ones are dropped."""

SPEED_OPTIONS_MARK = "<!-- speed options: replay/page.py writes them here from replay.player.SPEEDS -->"
"""Where index.html's speed menu gets its options."""

_FRACTIONS = {0.25: "¼", 0.5: "½"}


def speed_option(speed: float) -> str:
    """One <option> of the speed menu. Its value is what replay.js reads and sets: the speed as
    JavaScript's String() writes the number, or "max" for as fast as the service answers (inf)."""
    if math.isinf(speed):
        value, label = "max", "max"
    else:
        value, label = f"{speed:g}", f"{_FRACTIONS.get(speed, f'{speed:g}')}×"
    selected = " selected" if speed == 1.0 else ""
    return f'<option value="{html.escape(value)}"{selected}>{html.escape(label)}</option>'


def index_page(speeds: tuple[float, ...] = SPEEDS) -> str:
    """index.html with its speed menu: one option per speed the player offers."""
    page = (STATIC_DIR / "index.html").read_text(encoding="utf-8")
    if SPEED_OPTIONS_MARK not in page:
        raise RuntimeError(f"{STATIC_DIR / 'index.html'} has lost its speed options mark")
    options = "\n          ".join(speed_option(s) for s in speeds)  # indented as the mark is
    return page.replace(SPEED_OPTIONS_MARK, options)


class _Page:
    """One connected page: its outgoing frames, newest kept."""

    def __init__(self, websocket: WebSocket):
        self.websocket = websocket
        self.queue: deque[str] = deque()
        self.ready = asyncio.Event()


class PageHub:
    """Every page watching the replay."""

    def __init__(self, hello: Callable[[], list[str]], on_control: Callable[[dict], None], stats: ReplayStats):
        self.hello = hello  # the messages a page gets first: road, recording, state; the latest frame
        self.on_control = on_control
        self.stats = stats
        self._pages: set[_Page] = set()

    @property
    def pages(self) -> int:
        return len(self._pages)

    def broadcast(self, message: str, droppable: bool = True) -> None:
        """Queues message for every page; a frame (droppable) pushes out the oldest queued frame
        of a page that is PAGE_QUEUE_FRAMES behind."""
        for page in self._pages:
            if droppable and len(page.queue) >= PAGE_QUEUE_FRAMES:
                page.queue.popleft()
                self.stats.dropped += 1
            page.queue.append(message)
            page.ready.set()

    async def serve(self, websocket: WebSocket) -> None:
        await websocket.accept()
        page = _Page(websocket)
        page.queue.extend(self.hello())
        page.ready.set()
        self._pages.add(page)
        sender = asyncio.create_task(self._send(page))
        try:
            while True:
                text = await websocket.receive_text()
                try:
                    message = json.loads(text)
                except ValueError:
                    continue  # a page bug; nothing to answer
                if not isinstance(message, dict):
                    continue
                if message.get("type") == "lag":
                    self.stats.add_page_report(message)
                elif message.get("type") == "control":
                    try:
                        self.on_control(message)
                    except ValueError as exc:
                        logger.warning("page control %r refused: %s", message, exc)
        except (WebSocketDisconnect, RuntimeError):
            pass  # the page was closed or reloaded
        finally:
            self._pages.discard(page)
            sender.cancel()

    async def _send(self, page: _Page) -> None:
        try:
            while True:
                await page.ready.wait()
                page.ready.clear()
                while page.queue:
                    await page.websocket.send_text(page.queue.popleft())
        except (WebSocketDisconnect, RuntimeError, OSError):
            pass  # gone: serve() notices and removes it


def create_app(hub: PageHub, stats: Callable[[], dict]) -> Starlette:
    """The page server's routes over hub; stats() is what GET /stats answers."""

    page = index_page()

    async def index(request) -> HTMLResponse:
        # no-store: a reloaded page must not run an older replay.js than the server's
        return HTMLResponse(page, headers={"Cache-Control": "no-store"})

    async def stats_route(request) -> JSONResponse:
        return JSONResponse(stats())

    return Starlette(
        routes=[
            Route("/", index),
            Route("/stats", stats_route),
            WebSocketRoute("/ws", hub.serve),
            Mount("/static", StaticFiles(directory=STATIC_DIR), name="static"),
        ]
    )
