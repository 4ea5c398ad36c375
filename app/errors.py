"""Domain errors of the service, each knowing its HTTP status and error code, and the one place
that turns them into HTTP answers.

Every error body, REST or WebSocket, has the same shape:
    {"error": {"code": "...", "message": "...", "field": "tracks[3].x" | null,
               "track_id": "831" | null, "details": [{"field": ..., "message": ...}, ...]}}
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any, ClassVar

from fastapi.exceptions import RequestValidationError
from pydantic import ValidationError
from starlette.exceptions import HTTPException
from starlette.requests import Request
from starlette.responses import JSONResponse, Response

logger = logging.getLogger("trajpred.service")

MAX_DETAILS = 20
"""Most validation problems listed in one error body: a 1,024-track request with every history
one step short would otherwise answer with a thousand identical lines."""


class ServiceError(Exception):
    """Base of the family: a problem with a status, a stable code and a human-readable message."""

    status: ClassVar[int] = 500
    code: ClassVar[str] = "internal"

    def __init__(
        self,
        message: str,
        *,
        field: str | None = None,
        track_id: str | None = None,
        details: Sequence[dict[str, str | None]] = (),
        code: str | None = None,
        status: int | None = None,
    ):
        super().__init__(message)
        self.message = message
        self.field = field
        self.track_id = track_id
        self.details = list(details)
        # Instance overrides of the class defaults, for errors translated from elsewhere.
        if code is not None:
            self.code = code
        if status is not None:
            self.status = status

    def headers(self) -> dict[str, str]:
        """Extra HTTP headers of the answer."""
        return {}

    def body(self) -> dict[str, Any]:
        """The JSON error body (see the module docstring)."""
        error: dict[str, Any] = {"code": self.code, "message": self.message}
        error["field"] = self.field
        error["track_id"] = self.track_id
        if self.details:
            error["details"] = self.details
        return {"error": error}


class InvalidInput(ServiceError):
    """The request is well-formed HTTP but its content breaks the API contract."""

    status = 422
    code = "invalid_input"


class InvalidJSON(InvalidInput):
    """The body or message is not JSON at all."""

    code = "invalid_json"


class TooManyTracks(InvalidInput):
    """More tracks than a request or a stream connection may carry."""

    code = "too_many_tracks"


class OutOfOrder(InvalidInput):
    """A stream frame whose time is not later than the previous frame's."""

    code = "out_of_order"


class PayloadTooLarge(ServiceError):
    """A request body or WebSocket message over its configured size limit."""

    status = 413
    code = "payload_too_large"


class Unauthorized(ServiceError):
    """No API key, or the wrong one, on a route that requires it (see app/security.py)."""

    status = 401
    code = "unauthorized"

    def headers(self) -> dict[str, str]:
        return {"WWW-Authenticate": "Bearer"}


class NotFound(ServiceError):
    """No route at this path."""

    status = 404
    code = "not_found"


class MethodNotAllowed(ServiceError):
    """The route exists, not with this HTTP method."""

    status = 405
    code = "method_not_allowed"


class Unavailable(ServiceError):
    """Temporarily unable to answer; the client should retry after `retry_after_s`."""

    status = 503
    code = "unavailable"

    def __init__(self, message: str, *, retry_after_s: int = 1, **kwargs: Any):
        super().__init__(message, **kwargs)
        self.retry_after_s = retry_after_s

    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)}

    def body(self) -> dict[str, Any]:
        body = super().body()
        body["error"]["retry_after_s"] = self.retry_after_s
        return body


class Overloaded(Unavailable):
    """The inference queue is full: refused at once rather than queued without bound."""

    code = "overloaded"


class ModelNotReady(Unavailable):
    """No model is loaded (yet, or it failed to load: see /readyz)."""

    code = "model_not_ready"


class ShuttingDown(Unavailable):
    """The service is stopping; work still queued is refused."""

    code = "shutting_down"


class FrameSkipped(ServiceError):
    """A stream frame that was taken into its tracks' histories but not predicted: it could not be
    answered within its deadline, or a newer frame of the same stream was already waiting. The
    next frame is predicted as usual; the body says which frame (`t`) and why (`reason`)."""

    status = 503
    code = "frame_skipped"

    def __init__(self, message: str, *, t: float, reason: str, **kwargs: Any):
        super().__init__(message, field="t", **kwargs)
        self.t = t
        self.reason = reason  # "deadline" | "superseded"

    def body(self) -> dict[str, Any]:
        body = super().body()
        body["error"]["t"] = self.t
        body["error"]["reason"] = self.reason
        return body


def field_path(loc: Sequence[str | int], root: str | None = None) -> str | None:
    """('tracks', 3, 'x', 7) -> 'tracks[3].x[7]'; the empty location is `root`."""
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path or root


def from_validation_error(exc: ValidationError, root: str | None = None) -> InvalidInput:
    """A pydantic ValidationError as one InvalidInput naming the first bad field and listing all."""
    return from_problems(exc.errors(include_url=False, include_context=False, include_input=False), root)


def from_problems(problems: Sequence[dict[str, Any]], root: str | None = None) -> InvalidInput:
    """Pydantic-style problems ({"type", "loc", "msg"}) as one InvalidInput, the first named."""
    details = [{"field": field_path(p["loc"], root), "message": p["msg"]} for p in problems[:MAX_DETAILS]]
    first = problems[0]
    if first["type"] == "json_invalid":
        return InvalidJSON(first["msg"], field=root)  # "Invalid JSON: EOF while parsing ... column 26"
    field = details[0]["field"]
    more = f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""
    return InvalidInput(f"{field or 'body'}: {first['msg']}{more}", field=field, details=details)


def error_response(exc: ServiceError) -> Response:
    """The HTTP answer for a domain error."""
    return JSONResponse(exc.body(), status_code=exc.status, headers=exc.headers())


async def handle_service_error(request: Request, exc: Exception) -> Response:
    """The one handler: domain errors, and foreign errors translated into domain errors first."""
    if isinstance(exc, ServiceError):
        error = exc
    elif isinstance(exc, HTTPException):
        # Starlette's own 404 / 405 for unknown paths and methods, in our envelope.
        kinds: dict[int, type[ServiceError]] = {404: NotFound, 405: MethodNotAllowed}
        kind = kinds.get(exc.status_code)
        if kind is not None:
            error = kind(str(exc.detail))
        else:
            error = ServiceError(str(exc.detail), status=exc.status_code, code="http_error")
    elif isinstance(exc, RequestValidationError):
        # FastAPI's own parameter validation; its locations start with "body", "query", ...
        error = from_problems(exc.errors())
    elif isinstance(exc, ValidationError):
        error = from_validation_error(exc)
    else:
        # A bug: log it with its traceback once, answer without leaking internals.
        logger.exception("unhandled error on %s %s", request.method, request.url.path)
        error = ServiceError("internal error")
    response = error_response(error)
    if isinstance(exc, HTTPException) and exc.headers:
        # Starlette's own headers, such as the Allow of a 405 (required by RFC 9110), survive
        # the translation into our envelope.
        response.headers.update(exc.headers)
    return response
