"""The bench's first, checked request of an HTTP scenario waits out 503s (the service refusing REST
behind stream frames as a mixed scenario starts), and gives up on them after PROBE_PATIENCE_S."""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from benchmarks import load


@pytest.fixture
def refusing_server():
    """A real HTTP server that answers 503 (Retry-After: 0) to its first `refusals` POSTs, then 200."""
    state = {"refusals": 2, "posts": 0}

    class Handler(BaseHTTPRequestHandler):
        def do_POST(self):  # noqa: N802 (http.server's name)
            self.rfile.read(int(self.headers["content-length"]))
            state["posts"] += 1
            refused = state["posts"] <= state["refusals"]
            body = b'{"error": {"code": "overloaded"}}' if refused else b'{"ok": true}'
            self.send_response(503 if refused else 200)
            if refused:
                self.send_header("retry-after", "0")
            self.send_header("content-length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{server.server_address[1]}/v1/predict", state
    server.shutdown()


def test_the_probe_retries_a_503_and_returns_the_first_other_answer(refusing_server):
    url, state = refusing_server
    r = load._probe(url, b"{}")
    assert (r.status_code, state["posts"]) == (200, 3)


def test_the_probe_gives_up_after_its_patience(refusing_server, monkeypatch):
    url, state = refusing_server
    state["refusals"] = 10**6
    monkeypatch.setattr(load, "PROBE_PATIENCE_S", 0.3)
    assert load._probe(url, b"{}").status_code == 503
    assert state["posts"] >= 2
