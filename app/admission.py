"""Admission control in front of the prediction route: refuse early, before the body is read.

The batcher's queue refuses work it cannot take (app/batcher.py), but only after the event loop
has read and parsed the request, which for a 64-track body costs more than the refusal saves.
Past capacity those parses pile up on the event loop, and then even the refusals wait behind
them: measured before this middleware, 2.5 x overload gave 503s with a p99 of 20-33 s.

So POST /v1/predict is admitted here first, from its headers alone:

- at most `max_in_flight` such requests are between admission and their answer; one more is
  refused at once. This bounds the bodies held in memory and the parsing queued on the loop;
- while the batcher would refuse even one track (`refusal()`: its queue full, or holding more
  than max_queue_wait_ms of work), a new request is refused without being read, since the
  batcher would refuse it anyway once parsed.

The count is also what tells the route whether its request is alone (app/batcher.py runs a
lone small request on the event loop rather than handing it to a worker): `RequestsInFlight` is
shared by this middleware, which counts, and the route, which reads.

With several server processes on the host (app/processes.py), `max_in_flight` is the host's
limit, not each process's: every process counts its own requests in a slot of memory shared by
all of them (`HostCounter`) and admits against the sum. Dividing the limit among the processes
instead would refuse work on one process while another sits idle, since the kernel spreads
connections, not load. Two processes deciding at the same instant may both admit the last place:
the host is then over the limit by at most `processes - 1`, which bounds memory as well. The
queue bounds (`refusal()`) stay each process's own: a request waits in the queue of the process
that took it, so that queue's length and drain rate are what its wait depends on.

A refusal is the service's usual 503 `overloaded` error with Retry-After. Other routes (health,
metrics, model, the stream handshake) are never refused here: a probe must see an overloaded
service as alive.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from typing import Protocol

from starlette.types import ASGIApp, Receive, Scope, Send

from app.errors import Overloaded, error_response

ADMITTED_PATH = "/v1/predict"


CROWD_MEMORY_S = 0.5
"""After two requests were last in flight together, how long no request counts as alone, s."""


class HostCounter(Protocol):
    """Requests in flight on the whole host (app.processes.ProcessGroup): this process counts its
    own, any process reads the sum."""

    def enter(self) -> None: ...

    def leave(self) -> None: ...

    def in_flight(self) -> int: ...


class RequestsInFlight:
    """POST /v1/predict requests admitted and not yet answered (touched on the event loop only),
    and whether the one asking is alone: the sign that batching has nothing to gain for it.

    `host`: the count shared by the host's server processes, None for a process serving alone."""

    def __init__(self, host: HostCounter | None = None) -> None:
        self._count = 0
        self._crowded_at = -math.inf  # time.monotonic() s when two or more were last in flight
        self._host = host

    @property
    def count(self) -> int:
        """This process's requests in flight."""
        return self._count

    @property
    def host_count(self) -> int:
        """The host's requests in flight: every process's (this one's alone without a host)."""
        return self._count if self._host is None else self._host.in_flight()

    def enter(self) -> None:
        self._count += 1
        if self._host is not None:
            self._host.enter()
        if self._count > 1:
            self._crowded_at = time.monotonic()

    def leave(self) -> None:
        self._count -= 1
        if self._host is not None:
            self._host.leave()

    async def alone(self) -> bool:
        """True if the caller's request is the only one in flight and has been for a while.

        In this process: the other processes have event loops and workers of their own.

        Run from a request's task. Work run on the event loop because its request is alone holds
        back the requests whose bytes are waiting to be read, which are not counted yet; if each
        of those were then alone in turn, a burst would be served one at a time on one core. So
        the answer is no for CROWD_MEMORY_S after any moment of two in flight, and yes only after
        one turn of the loop, in which the requests already received get to count themselves.
        """
        if not self._quiet():
            return False
        await asyncio.sleep(0)
        return self._quiet()

    def _quiet(self) -> bool:
        return self._count <= 1 and time.monotonic() - self._crowded_at >= CROWD_MEMORY_S


class AdmissionMiddleware:
    """Counts POST /v1/predict requests in flight and refuses the ones over the limit (503)."""

    def __init__(
        self,
        app: ASGIApp,
        *,
        max_in_flight: int,
        refusal: Callable[[], str | None],
        retry_after_s: int = 1,
        in_flight: RequestsInFlight | None = None,
    ) -> None:
        self.app = app
        self.max_in_flight = max_in_flight
        self.refusal = refusal  # why the inference queue would refuse one more track now, or None
        self.retry_after_s = retry_after_s
        self.requests = in_flight if in_flight is not None else RequestsInFlight()

    @property
    def in_flight(self) -> int:
        """Requests in flight against the limit: the host's."""
        return self.requests.host_count

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["path"] != ADMITTED_PATH or scope["method"] != "POST":
            await self.app(scope, receive, send)
            return
        in_flight = self.in_flight  # read once: with several processes it is a shared sum that moves
        if in_flight >= self.max_in_flight:
            reason = f"{in_flight} requests in flight, limit {self.max_in_flight} (max_in_flight_requests)"
        else:
            reason = self.refusal()
        if reason is not None:
            # The body is left unread: uvicorn discards it, and the connection stays usable.
            refusal = Overloaded(f"service overloaded: {reason}", retry_after_s=self.retry_after_s)
            await error_response(refusal)(scope, receive, send)
            return
        self.requests.enter()
        try:
            await self.app(scope, receive, send)
        finally:
            self.requests.leave()
