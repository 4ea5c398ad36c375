"""A body over max_body_bytes is answered 413 even to a client that sends its whole body before it
reads (Python's urllib, which also asks the server to close the connection after the answer).

Closing a socket with unread data in it makes the kernel reset the connection, and the reset
destroys the 413 still unread at the client; so the server reads the rest of a refused body
(app/service.py, read_body) up to a bound before it answers.
"""

from __future__ import annotations

import asyncio
import http.client
import json
import socket
import time
import urllib.error
import urllib.request
from collections.abc import Iterable, Iterator

import pytest

from app import service
from app.errors import PayloadTooLarge
from tests.service.real_server import Server, serving

BIG = 22 * 1024 * 1024  # the reported case: 22 MB of JSON, over the 4 MiB default limit


@pytest.fixture(scope="module")
def server(untrained_model_dir, tmp_path_factory) -> Iterator[Server]:
    with serving(untrained_model_dir, tmp_path_factory.mktemp("body_limit") / "serve.log") as s:
        yield s


def _big_json_body(size: int = BIG) -> bytes:
    track = {"track_id": "t", "x": [5.5] * 50, "y": [float(k) for k in range(50)]}
    one = len(json.dumps(track)) + 2
    return json.dumps({"tracks": [track] * (size // one + 1)}).encode()


def _assert_413(status: int, body: bytes) -> None:
    assert status == 413, body[:300]
    assert json.loads(body)["error"]["code"] == "payload_too_large"


def _raw_exchange(server: Server, head: bytes, body_chunks: Iterable[bytes] = ()) -> bytes:
    """Sends head and every body chunk without reading, then reads until the server closes."""
    with socket.create_connection(("127.0.0.1", server.port), timeout=30) as s:
        s.sendall(head)
        for chunk in body_chunks:
            s.sendall(chunk)
        answer = b""
        while data := s.recv(65536):
            answer += data
    return answer


def _status_and_body(answer: bytes) -> tuple[int, bytes]:
    head, _, body = answer.partition(b"\r\n\r\n")
    return int(head.split(b" ", 2)[1]), body


@pytest.mark.slow
def test_urllib_sending_22_mb_gets_the_413(server):
    request = urllib.request.Request(
        server.url + "/v1/predict", data=_big_json_body(), headers={"Content-Type": "application/json"}
    )
    with pytest.raises(urllib.error.HTTPError) as caught:
        urllib.request.urlopen(request, timeout=30)
    _assert_413(caught.value.code, caught.value.read())


def _chunked(body: bytes, size: int = 256 * 1024) -> Iterator[bytes]:
    for start in range(0, len(body), size):
        piece = body[start : start + size]
        yield b"%x\r\n%s\r\n" % (len(piece), piece)
    yield b"0\r\n\r\n"


@pytest.mark.slow
@pytest.mark.parametrize("framing", ["content-length", "chunked"])
def test_a_client_that_sends_everything_and_then_reads_gets_the_413(server, framing):
    body = _big_json_body()
    length = f"Content-Length: {len(body)}" if framing == "content-length" else "Transfer-Encoding: chunked"
    head = (
        f"POST /v1/predict HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n{length}\r\n"
        "Connection: close\r\n\r\n"
    ).encode()
    chunks = [body] if framing == "content-length" else _chunked(body)
    _assert_413(*_status_and_body(_raw_exchange(server, head, chunks)))


@pytest.mark.slow
def test_the_connection_serves_the_next_request_after_a_413(server):
    connection = http.client.HTTPConnection("127.0.0.1", server.port, timeout=30)
    try:
        connection.request("POST", "/v1/predict", body=_big_json_body(5 * 1024 * 1024))
        response = connection.getresponse()
        _assert_413(response.status, response.read())
        connection.request("GET", "/healthz")
        assert connection.getresponse().status == 200
    finally:
        connection.close()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("case", "headers"),
    [
        ("over the drain bound", f"Content-Length: {service.DRAIN_MAX_BYTES + 1}"),
        ("waiting for 100 Continue", f"Content-Length: {BIG}\r\nExpect: 100-continue"),
    ],
)
def test_a_body_not_worth_waiting_for_is_refused_at_once(server, case, headers):
    head = f"POST /v1/predict HTTP/1.1\r\nHost: 127.0.0.1\r\n{headers}\r\nConnection: close\r\n\r\n".encode()
    started = time.monotonic()
    answer = _raw_exchange(server, head)  # no body at all: the answer cannot wait for it
    assert time.monotonic() - started < service.DRAIN_MAX_S / 2, case
    assert not answer.startswith(b"HTTP/1.1 100"), case
    _assert_413(*_status_and_body(answer))


class _SlowBody:
    """A request whose body arrives in 1 MiB pieces, one every `gap_s`, for ever."""

    def __init__(self, gap_s: float):
        self.gap_s = gap_s
        self.headers: dict[str, str] = {}
        self.read_bytes = 0

    async def stream(self):
        while True:
            await asyncio.sleep(self.gap_s)
            self.read_bytes += 1 << 20
            yield b" " * (1 << 20)


def test_draining_a_stalling_body_stops_at_the_time_bound(monkeypatch):
    monkeypatch.setattr(service, "DRAIN_MAX_S", 0.3)
    request = _SlowBody(gap_s=0.05)
    started = time.monotonic()
    with pytest.raises(PayloadTooLarge):
        asyncio.run(service.read_body(request, limit_bytes=1000))
    assert 0.3 <= time.monotonic() - started < 1.5
    assert request.read_bytes < service.DRAIN_MAX_BYTES


def test_draining_stops_at_the_byte_bound(monkeypatch):
    monkeypatch.setattr(service, "DRAIN_MAX_BYTES", 8 << 20)
    request = _SlowBody(gap_s=0.0)
    with pytest.raises(PayloadTooLarge):
        asyncio.run(service.read_body(request, limit_bytes=1000))
    assert request.read_bytes == (8 << 20) + (1 << 20)  # the piece that went over, then no more
