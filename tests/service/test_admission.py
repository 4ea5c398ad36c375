"""Admission control: POST /v1/predict refused from its headers, before its body is read."""

from __future__ import annotations

import asyncio
import json

import pytest

from app import admission
from app.admission import AdmissionMiddleware, RequestsInFlight


class HeldApp:
    """An ASGI app that reads the body, then waits for `release` before answering 200."""

    def __init__(self) -> None:
        self.release = asyncio.Event()
        self.calls = 0

    async def __call__(self, scope, receive, send) -> None:
        self.calls += 1
        await receive()
        await self.release.wait()
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})


async def call(app, path: str = "/v1/predict", method: str = "POST") -> tuple[dict, bool]:
    """Runs one request through `app`: (response start message with body, whether the body was read)."""
    read = False
    sent: dict = {}

    async def receive() -> dict:
        nonlocal read
        read = True
        return {"type": "http.request", "body": b"{}", "more_body": False}

    async def send(message: dict) -> None:
        if message["type"] == "http.response.start":
            sent.update(status=message["status"], headers=dict(message["headers"]))
        else:
            sent["body"] = sent.get("body", b"") + message.get("body", b"")

    scope = {"type": "http", "path": path, "method": method, "headers": []}
    await app(scope, receive, send)
    return sent, read


def test_a_request_over_the_in_flight_limit_gets_503_unread_and_the_next_one_is_admitted():
    async def main():
        inner = HeldApp()
        app = AdmissionMiddleware(inner, max_in_flight=1, refusal=lambda: None, retry_after_s=2)
        first = asyncio.ensure_future(call(app))
        await asyncio.sleep(0.01)
        assert app.in_flight == 1
        refused, refused_read = await call(app)
        probe = asyncio.ensure_future(call(app, path="/healthz", method="GET"))  # also held by the app
        await asyncio.sleep(0.01)
        inner.release.set()
        answered, _ = await first
        other_route, _ = await probe
        after, _ = await call(app)  # the place is free again
        return refused, refused_read, answered, after, app.in_flight, other_route

    refused, refused_read, answered, after, in_flight, other_route = asyncio.run(main())
    assert refused["status"] == 503 and not refused_read
    assert refused["headers"][b"retry-after"] == b"2"
    error = json.loads(refused["body"])["error"]
    assert error["code"] == "overloaded" and "max_in_flight_requests" in error["message"]
    assert answered["status"] == 200 and after["status"] == 200 and in_flight == 0
    assert other_route["status"] == 200  # passed on while the limit was reached: not counted, not refused


def test_a_saturated_queue_refuses_before_reading():
    async def main():
        inner = HeldApp()
        inner.release.set()
        reasons = ["inference queue full (9 tracks waiting, limit 9)"]
        app = AdmissionMiddleware(inner, max_in_flight=8, refusal=lambda: reasons[0])
        refused = await call(app)
        reasons[0] = None
        admitted = await call(app)
        return refused, admitted, inner.calls

    (refused, refused_read), (admitted, admitted_read), calls = asyncio.run(main())
    assert refused["status"] == 503 and not refused_read
    assert "inference queue full" in json.loads(refused["body"])["error"]["message"]
    assert admitted["status"] == 200 and admitted_read and calls == 1


def test_a_failing_request_gives_its_place_back():
    class Failing:
        async def __call__(self, scope, receive, send):
            raise RuntimeError("boom")

    async def main():
        app = AdmissionMiddleware(Failing(), max_in_flight=1, refusal=lambda: None)
        for _ in range(3):
            try:
                await call(app)
            except RuntimeError:
                pass
        return app.in_flight

    assert asyncio.run(main()) == 0


def test_a_request_is_alone_only_with_none_other_in_flight_for_a_while(monkeypatch):
    monkeypatch.setattr(admission, "CROWD_MEMORY_S", 0.05)

    async def main():
        requests = RequestsInFlight()
        requests.enter()
        first = await requests.alone()
        requests.enter()  # a second one arrives
        together = await requests.alone()
        requests.leave()
        just_after = await requests.alone()  # alone again, but the crowd was a moment ago
        await asyncio.sleep(0.06)
        later = await requests.alone()
        requests.leave()
        return first, together, just_after, later, requests.count

    assert asyncio.run(main()) == (True, False, False, True, 0)


@pytest.mark.parametrize("others", [1, 5])
def test_requests_received_together_are_never_alone(others):
    # Tasks started in one turn of the loop, as a burst read from several sockets: the first
    # asks while the others have not counted themselves yet, and must still not be alone.
    async def main():
        requests = RequestsInFlight()

        async def request() -> bool:
            requests.enter()
            try:
                return await requests.alone()
            finally:
                requests.leave()

        return await asyncio.gather(*(request() for _ in range(1 + others)))

    assert asyncio.run(main()) == [False] * (1 + others)
