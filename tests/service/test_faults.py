"""Faults: a model that cannot be served is never served, and SIGTERM under load loses nothing.

The model faults run in-process (fast); the shutdown test runs a real `trajpred serve` process
with the helpers of test_e2e.py.
"""

from __future__ import annotations

import json
import logging
import re
import shutil
import signal
import threading
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from app.security import redact_paths
from app.service import create_app
from app.settings import Settings
from tests.service.real_server import Server
from tests.service.test_e2e import track


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # a copy cut off half-way, as by a full disk


def _edit_manifest(model_dir: Path, edit) -> None:
    path = model_dir / "manifest.json"
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))


def _swap_classes(m: dict) -> None:
    m["contract"]["intentions"] = list(reversed(m["contract"]["intentions"]))


FAULTS = {
    "intention.onnx missing": lambda d: (d / "intention.onnx").unlink(),
    "trajectory.onnx missing": lambda d: (d / "trajectory.onnx").unlink(),
    "intention.onnx truncated": lambda d: _truncate(d / "intention.onnx"),
    "trajectory.onnx empty": lambda d: (d / "trajectory.onnx").write_bytes(b""),
    "manifest truncated": lambda d: _truncate(d / "manifest.json"),
    "manifest without contract": lambda d: _edit_manifest(d, lambda m: m.pop("contract")),
    "contract: other history length": lambda d: _edit_manifest(d, lambda m: m["contract"].update(history_steps=30)),
    "contract: classes reordered": lambda d: _edit_manifest(d, _swap_classes),
    "contract: other version": lambda d: _edit_manifest(d, lambda m: m["contract"].update(version="999")),
    "model dir missing": lambda d: shutil.rmtree(d),
}


@pytest.fixture
def broken(request, tmp_path, untrained_model_dir) -> Path:
    model_dir = tmp_path / "store" / "untrained" / "test"
    shutil.copytree(untrained_model_dir, model_dir)
    FAULTS[request.param](model_dir)
    return model_dir


@pytest.mark.parametrize("broken", list(FAULTS), indirect=True)
def test_a_broken_model_is_never_served_and_the_log_says_why_once(broken, tmp_path, wait_until, caplog, make_history):
    with caplog.at_level(logging.INFO):
        with TestClient(create_app(Settings(model_dir=broken))) as client:
            wait_until(lambda: client.get("/readyz").json()["reason"] != "loading model")
            # "Never" as far as a test can say: still unready a while after loading gave up.
            for _ in range(5):
                r = client.get("/readyz")
                assert r.status_code == 503 and r.json()["ready"] is False, r.text
                time.sleep(0.05)
            reason = r.json()["reason"]
            assert reason and str(tmp_path) not in reason  # the why, without the server's paths
            body = {"tracks": [{"track_id": "a", **make_history()}]}
            predict = client.post("/v1/predict", json=body)
            assert predict.status_code == 503, predict.text
            assert predict.json()["error"]["code"] == "model_not_ready"
            assert "predictions" not in predict.text  # never a guess
            assert predict.headers["retry-after"] == "1"
            with client.websocket_connect("/v1/stream") as ws:
                assert ws.receive_json()["error"]["code"] == "model_not_ready"
    problems = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(problems) == 1, [r.getMessage() for r in problems]
    line = problems[0].getMessage()
    assert "\n" not in line and problems[0].exc_info is None, line  # one line, no traceback
    assert redact_paths(line) == f"not ready: {reason}"  # the log: the same reason, paths in full


# SIGTERM while requests are in flight -------------------------------------------------------

IN_FLIGHT = 3
TRACKS = 1024
EXIT_WITHIN_S = 20.0  # cli_serve.GRACEFUL_SHUTDOWN_S (10) plus start-up slack on busy cores


@pytest.mark.slow
def test_sigterm_lets_requests_in_flight_finish_and_refuses_new_ones(untrained_model_dir, tmp_path):
    # One worker taking 8 tracks a batch makes 3 x 1,024 tracks last seconds, so the requests are
    # surely still in flight when the signal comes. The queue-wait bound is off, or seconds of
    # queued work would (rightly) be refused.
    s = Server(
        untrained_model_dir,
        tmp_path / "serve.log",
        *("--workers", "1", "--max-batch-tracks", "8", "--max-queue-wait-ms", "0"),
    )
    body = {"tracks": [track(str(i), 1 + i % 5, 10.0 + i % 20, 0.0) for i in range(TRACKS)]}
    results: list[httpx.Response | Exception] = []

    def post() -> None:
        try:
            results.append(httpx.post(s.url + "/v1/predict", json=body, timeout=60.0))
        except Exception as exc:  # recorded, judged below
            results.append(exc)

    try:
        s.wait_ready()
        threads = [threading.Thread(target=post) for _ in range(IN_FLIGHT)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:  # until the server holds all of them
            metrics = httpx.get(s.url + "/metrics", timeout=5.0).text
            queued = float(re.search(r"^trajpred_queue_tracks (\S+)$", metrics, re.M).group(1))
            if queued > (IN_FLIGHT - 1) * TRACKS:
                break
            time.sleep(0.02)
        else:
            pytest.fail("requests never queued")
        signalled = time.monotonic()
        s.process.send_signal(signal.SIGTERM)

        # New connections are refused at once, while the old requests still run.
        refused = None
        while time.monotonic() - signalled < 5.0:
            try:
                httpx.get(s.url + "/healthz", timeout=1.0)
            except (httpx.ConnectError, httpx.RemoteProtocolError, httpx.ReadError) as exc:
                # Refused, or a connection the kernel had queued as the listener closed: that one
                # is closed unanswered or reset (ECONNRESET, depending on when the close meets it).
                # Either way the new request was not taken.
                refused = exc
                break
            time.sleep(0.05)
        assert refused is not None, "still accepting connections 5 s after SIGTERM"
        assert s.process.poll() is None, "exited before finishing the requests in flight"

        for t in threads:
            t.join(EXIT_WITHIN_S)
        assert s.process.wait(EXIT_WITHIN_S) == 0, s.output()
        assert time.monotonic() - signalled < EXIT_WITHIN_S
    finally:
        s.stop()
    assert len(results) == IN_FLIGHT
    for r in results:
        assert isinstance(r, httpx.Response), repr(r)
        assert r.status_code == 200, r.text[:300]
        assert [p["track_id"] for p in r.json()["predictions"]] == [str(i) for i in range(TRACKS)]
    assert "Traceback" not in s.output(), s.output()


@pytest.mark.slow
def test_sigterm_with_a_stream_client_that_never_reads_exits_cleanly(untrained_model_dir, tmp_path):
    # The client sends frames and reads nothing (not even into a library's buffer), so the
    # handler ends up blocked sending an answer and uvicorn has to cancel it once its graceful
    # shutdown times out.
    from app.cli_serve import GRACEFUL_SHUTDOWN_S
    from tests.service.raw_ws import NeverReadingClient
    from tests.service.test_stream_abuse import _answered_frames, _frame

    # Every frame predicted, none skipped: a skipped frame's answer is small, and the socket
    # buffers fill with whole answers within seconds but with skips only after minutes.
    s = Server(untrained_model_dir, tmp_path / "serve.log", "--stream-deadline-ms", "0")
    stop = threading.Event()
    try:
        s.wait_ready()
        ws = NeverReadingClient("127.0.0.1", s.port)

        def send_frames() -> None:
            try:
                for k in range(100_000):
                    if stop.is_set():
                        return
                    ws.send_text(json.dumps(_frame(0.1 * k, 100)))
                    time.sleep(0.05)  # paced: each frame predicted, not superseded by the next
            except Exception:
                pass  # the server closed the connection under it

        sender = threading.Thread(target=send_frames, daemon=True)
        sender.start()
        # Until the server holds back: its answered-frame count stops growing for a second once
        # the socket buffers are full and the handler waits to send.
        counts: list[float] = []
        deadline = time.monotonic() + 60.0
        while not (len(counts) > 4 and counts[-1] > 0 and counts[-1] == counts[-5]):
            assert time.monotonic() < deadline, f"the server never held back: {counts[-5:]}"
            time.sleep(0.25)
            counts.append(_answered_frames(s))
        s.process.send_signal(signal.SIGTERM)
        code = s.process.wait(GRACEFUL_SHUTDOWN_S + 10)
        stop.set()
        ws.close()
    finally:
        stop.set()
        s.stop()
    assert code == 0, s.output()
    assert "Traceback" not in s.output(), s.output()
    assert "stream ended by the shutdown while its client was not reading" in s.output()
