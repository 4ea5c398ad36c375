"""Access control around the service: the optional API key, CORS, and keeping paths out of answers.

The API key is checked by one pure-ASGI middleware in front of every `/v1` route, HTTP and
WebSocket alike, so a route added later is covered without remembering a dependency. /healthz,
/readyz, /metrics and the docs stay open: probes and scrapers carry no credentials. The key is
compared with `hmac.compare_digest` so the time taken does not tell an attacker how many leading
bytes were right.
"""

from __future__ import annotations

import hmac
import re
from urllib.parse import parse_qs

from fastapi import FastAPI
from pydantic_core import to_json
from starlette.middleware.cors import CORSMiddleware
from starlette.types import ASGIApp, Receive, Scope, Send

from app.errors import Unauthorized, error_response

PROTECTED_PREFIX = "/v1"
"""Every route under this prefix requires the key when one is configured."""

API_KEY_HEADER = b"x-api-key"
API_KEY_QUERY = "api_key"
"""WebSocket only: browsers cannot set headers on a WebSocket handshake."""

WS_CLOSE_POLICY_VIOLATION = 1008  # RFC 6455: the message (here, the handshake) breaks a policy

# An absolute POSIX path of two or more components, e.g. /srv/models/x/intention.onnx.
_ABSOLUTE_PATH = re.compile(r"(?<![\w.~-])/(?:[\w.~-]+/)+([\w.~-]+)")


def redact_paths(text: str) -> str:
    """`text` with every absolute path cut to its last component: what a client may be told.

    Reasons such as "cannot load model from /srv/store/x/1: ..." are logged in full for the
    operator; answers only say "... from 1: ...", and never reveal the server's file layout."""
    return _ABSOLUTE_PATH.sub(r"\1", text)


def _presented_keys(scope: Scope) -> list[bytes]:
    """Every credential the client offered: X-API-Key, Authorization: Bearer, and for a WebSocket
    the api_key query parameter."""
    keys: list[bytes] = []
    for name, value in scope.get("headers", ()):
        if name == API_KEY_HEADER:
            keys.append(value.strip())
        elif name == b"authorization":
            scheme, _, token = value.strip().partition(b" ")
            if scheme.lower() == b"bearer":
                keys.append(token.strip())
    if scope["type"] == "websocket":
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        keys.extend(v.encode("utf-8") for v in query.get(API_KEY_QUERY, []))
    return keys


def key_matches(presented: list[bytes], expected: bytes) -> bool:
    """True if any presented key equals `expected`, each compared in constant time."""
    # Compare against every candidate (no early exit), so the answer time does not depend on
    # which of the headers carried the right key either.
    matched = False
    for key in presented:
        matched |= hmac.compare_digest(key, expected)
    return matched


class ApiKeyMiddleware:
    """Refuses HTTP requests and WebSocket handshakes under /v1 that lack the configured key.

    HTTP: 401 in the service's error envelope with `WWW-Authenticate: Bearer`. WebSocket: the
    connection is accepted, answered with the same error body as one message and closed with
    1008, because a browser sees neither the status nor the body of a refused handshake."""

    def __init__(self, app: ASGIApp, api_key: str) -> None:
        self.app = app
        self.expected = api_key.encode("utf-8")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket") or not _is_protected(scope["path"]):
            await self.app(scope, receive, send)
            return
        if key_matches(_presented_keys(scope), self.expected):
            await self.app(scope, receive, send)
            return
        error = Unauthorized(
            "missing or wrong API key: send it as 'X-API-Key: <key>' or 'Authorization: Bearer <key>'"
            + (f" (or the {API_KEY_QUERY} query parameter on a WebSocket)" if scope["type"] == "websocket" else "")
        )
        if scope["type"] == "http":
            await error_response(error)(scope, receive, send)
            return
        message = await receive()  # websocket.connect
        if message["type"] != "websocket.connect":
            return
        await send({"type": "websocket.accept"})
        await send({"type": "websocket.send", "text": to_json(error.body()).decode()})
        await send({"type": "websocket.close", "code": WS_CLOSE_POLICY_VIOLATION})


def _is_protected(path: str) -> bool:
    # "/v1" and "/v1/..." but not "/v10": a prefix match on the segment, not on characters.
    return path == PROTECTED_PREFIX or path.startswith(PROTECTED_PREFIX + "/")


def install(app: FastAPI, api_key: str | None, cors_origins: list[str]) -> None:
    """Adds the API key check (if a key is set) and CORS (if origins are set) to `app`.

    Call it just before adding the metrics middleware: Starlette runs the last added first, so
    requests then meet metrics (which count the refusals too), CORS (which must answer a
    browser's preflight, never carrying credentials, before the key is checked), the key check."""
    if api_key:
        app.add_middleware(ApiKeyMiddleware, api_key=api_key)
    if cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Content-Type", "Authorization", "X-API-Key"],
            expose_headers=["Retry-After"],
        )
