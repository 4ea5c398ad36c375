"""A minimal HTTP/1.1 client for load generators that share the server's cores.

httpx costs a few ms of CPU per request: on 2 cores, beside a server using both, an open-loop
generator on it fell tens of seconds behind its schedule at 2.5 x capacity, and its own lag was
measured as the server's latency (docs/RELIABILITY.md). This client writes pre-built requests on
keep-alive connections and reads status, headers and a Content-Length body, nothing else: about
a tenth of the cost. Not a general client: no chunked bodies, no TLS, no redirects.
"""

from __future__ import annotations

import asyncio


class RawHttpError(ConnectionError):
    """The connection failed or the answer was not an HTTP/1.1 answer with a Content-Length."""


class RawHttpPool:
    """Keep-alive connections to one host: each POST takes an idle one or opens one."""

    def __init__(self, host: str, port: int, timeout_s: float = 30.0):
        self.host, self.port, self.timeout_s = host, port, timeout_s
        self._idle: list[tuple[asyncio.StreamReader, asyncio.StreamWriter]] = []
        self._all: set[asyncio.StreamWriter] = set()

    async def post(self, path: str, body: bytes, content_type: str = "application/json") -> tuple[int, dict, bytes]:
        """(status, headers with lower-case names, body); RawHttpError on any failure."""
        request = (
            f"POST {path} HTTP/1.1\r\nHost: {self.host}:{self.port}\r\nContent-Type: {content_type}\r\n"
            f"Content-Length: {len(body)}\r\n\r\n"
        ).encode() + body
        try:
            return await asyncio.wait_for(self._exchange(request), self.timeout_s)
        except (OSError, asyncio.IncompleteReadError, ValueError, TimeoutError) as exc:
            raise RawHttpError(f"{type(exc).__name__}: {exc}") from exc

    async def _exchange(self, request: bytes) -> tuple[int, dict, bytes]:
        reused = bool(self._idle)
        reader, writer = self._idle.pop() if reused else await self._open()
        try:
            writer.write(request)
            await writer.drain()
            status_line = await reader.readline()
        except OSError:
            status_line = b""
        if not status_line and reused:
            # The server closed the idle connection (its keep-alive timeout) before reading this
            # request: nothing was answered, so send it again on a new one, as browsers and httpx do.
            self._discard(writer)
            reader, writer = await self._open()
            writer.write(request)
            await writer.drain()
            status_line = await reader.readline()
        try:
            if not status_line.startswith(b"HTTP/1.1 "):
                raise ValueError(f"not an HTTP/1.1 answer: {status_line[:80]!r}")
            headers = {}
            while (line := await reader.readline()) not in (b"\r\n", b""):
                name, _, value = line.decode("latin-1").partition(":")
                headers[name.strip().lower()] = value.strip()
            if "content-length" not in headers:
                raise ValueError("an answer without Content-Length")
            body = await reader.readexactly(int(headers["content-length"]))
        except BaseException:
            self._discard(writer)
            raise
        if headers.get("connection", "").lower() == "close":
            self._discard(writer)
        else:
            self._idle.append((reader, writer))
        return int(status_line.split()[1]), headers, body

    async def _open(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        reader, writer = await asyncio.open_connection(self.host, self.port, limit=2**22)
        self._all.add(writer)
        return reader, writer

    def _discard(self, writer: asyncio.StreamWriter) -> None:
        self._all.discard(writer)
        writer.close()

    async def close(self) -> None:
        for writer in list(self._all):
            writer.close()
        self._all.clear()
        self._idle.clear()
