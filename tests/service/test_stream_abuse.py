"""Abusive stream clients: oversize messages, too many tracks, time going backwards, a client that
never reads, and a thousand connect / disconnect cycles.

What the server does with a client that never reads: it answers frames one at a time and awaits
each send, so once the socket buffers are full it stops reading that client's frames; the
client's own sends then block (TCP backpressure). Nothing is queued per connection beyond one
frame and one answer, so memory stays bounded and other clients are served meanwhile.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import connect

from tests.service.real_server import Server, serving


def _frame(t: float, n: int, lane: int = 1) -> dict:
    return {
        "t": round(t, 6),
        "tracks": [{"track_id": str(i), "x": 3.6576 * (lane + 0.4), "y": 10.0 * i} for i in range(n)],
    }


# Protocol abuse, in-process ------------------------------------------------------------------


def test_an_oversize_message_is_refused_and_the_connection_survives(make_client):
    client = make_client(max_ws_message_bytes=2048)
    with client.websocket_connect("/v1/stream") as ws:
        big = json.dumps(_frame(0.0, 100))
        assert len(big) > 2048
        ws.send_text(big)
        error = ws.receive_json()["error"]
        assert error["code"] == "payload_too_large" and "2048" in error["message"]
        ws.send_json(_frame(0.1, 2))  # the refused frame changed nothing
        assert ws.receive_json()["warming_up"] == ["0", "1"]


def test_tracks_beyond_the_limit_are_refused_each_by_id(make_client):
    client = make_client(max_tracks_per_stream=3)
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_json(_frame(0.0, 5))
        errors = [ws.receive_json()["error"] for _ in range(2)]
        assert [(e["code"], e["track_id"]) for e in errors] == [("too_many_tracks", "3"), ("too_many_tracks", "4")]
        assert ws.receive_json()["warming_up"] == ["0", "1", "2"]


@pytest.mark.parametrize("second_t", [0.5, 1.0], ids=["earlier", "duplicate"])
def test_a_frame_not_later_than_the_last_is_refused_and_changes_nothing(client, second_t):
    with client.websocket_connect("/v1/stream") as ws:
        ws.send_json(_frame(1.0, 1))
        assert ws.receive_json()["warming_up"] == ["0"]
        ws.send_json(_frame(second_t, 1))
        error = ws.receive_json()["error"]
        assert error["code"] == "out_of_order" and error["field"] == "t"
        ws.send_json(_frame(1.1, 1))
        assert ws.receive_json()["t"] == 1.1


def test_a_duplicate_track_id_in_one_frame_is_refused(client):
    with client.websocket_connect("/v1/stream") as ws:
        frame = _frame(0.0, 1)
        frame["tracks"] *= 2
        ws.send_json(frame)
        assert ws.receive_json()["error"]["field"] == "tracks[1].track_id"


# Real server process -------------------------------------------------------------------------


def _rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


def _open_fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


@pytest.fixture(scope="module")
def server(untrained_model_dir, tmp_path_factory) -> Iterator[Server]:
    # One process, so that the pid whose memory and descriptors are watched is the one serving.
    with serving(untrained_model_dir, tmp_path_factory.mktemp("abuse") / "serve.log", processes=1) as s:
        yield s


NEVER_READ_S = 6.0
NEVER_READ_TRACKS = 100
RSS_GROWTH_LIMIT = 64 * 1024 * 1024  # far below what buffering every answer of the run would take


def _answered_frames(server: Server) -> float:
    metrics = httpx.get(server.url + "/metrics", timeout=5.0).text
    return sum(
        float(line.split()[-1]) for line in metrics.splitlines() if line.startswith("trajpred_stream_messages_total")
    )


@pytest.mark.slow
def test_a_client_that_never_reads_is_held_back_not_buffered(server):
    ws_url = server.url.replace("http://", "ws://") + "/v1/stream"
    pid = server.process.pid
    # Warm-up: the first inferences grow ONNX Runtime's arenas once; that is not buffering.
    warm = [{"track_id": str(i), "x": [5.0] * 50, "y": [1.5 * k for k in range(50)]} for i in range(NEVER_READ_TRACKS)]
    for _ in range(3):
        assert httpx.post(server.url + "/v1/predict", json={"tracks": warm}, timeout=30).status_code == 200
    answered_before, rss_before = _answered_frames(server), _rss_bytes(pid)
    sent = 0
    stop = threading.Event()

    with connect(ws_url, max_size=None) as ws:

        def flood() -> None:
            nonlocal sent
            try:
                for k in range(100_000):  # bounded; in practice stopped by the clock
                    if stop.is_set():
                        return
                    ws.send(json.dumps(_frame(0.1 * k, NEVER_READ_TRACKS)))
                    sent += 1
            except Exception:
                pass  # the socket closed under it at the end

        sender = threading.Thread(target=flood, daemon=True)
        started = time.monotonic()
        sender.start()
        peak = rss_before
        while time.monotonic() - started < NEVER_READ_S:
            time.sleep(0.5)
            peak = max(peak, _rss_bytes(pid))
            # Others are still served while this client is held back.
            assert httpx.get(server.url + "/healthz", timeout=5.0).status_code == 200
        answered = _answered_frames(server) - answered_before
        stop.set()
        frames_sent = sent
        # Shut the raw socket down rather than close_socket(): the flooding thread may be blocked in
        # send() holding the connection's lock (the server stopped reading), and shutdown() unblocks it.
        ws.socket.shutdown(socket.SHUT_RDWR)
        sender.join(10)
    # The server stopped taking frames once its answers could not be sent: it answered a small
    # fraction of what was sent (the rest waits in the kernel's socket buffers; permessage-deflate
    # lets thousands of these repetitive frames fit there) and its memory did not grow with them.
    assert answered < frames_sent / 4, (answered, frames_sent)
    assert peak - rss_before < RSS_GROWTH_LIMIT, (peak - rss_before, frames_sent)
    print(
        f"\nnever-reading client, {NEVER_READ_S:g} s: {frames_sent} frames of {NEVER_READ_TRACKS} tracks sent, "
        f"{answered:.0f} answered before the server held back; server RSS +{(peak - rss_before) / 2**20:.1f} MiB"
    )


CYCLES = 1000
FD_GROWTH_LIMIT = 5
CYCLE_RSS_GROWTH_LIMIT = 32 * 1024 * 1024


@pytest.mark.slow
def test_a_thousand_connect_disconnect_cycles_leak_nothing(server):
    ws_url = server.url.replace("http://", "ws://") + "/v1/stream"
    pid = server.process.pid

    def cycle(k: int) -> None:
        with connect(ws_url) as ws:
            ws.send(json.dumps(_frame(0.0, 3)))
            assert json.loads(ws.recv(timeout=10))["warming_up"] == ["0", "1", "2"]
            if k % 2:  # half leave politely, half just drop the socket
                return
            ws.close_socket()

    for k in range(50):  # warm-up: allocator pools, lazily built routes
        cycle(k)
    time.sleep(0.2)
    fds_before, rss_before = _open_fds(pid), _rss_bytes(pid)
    started = time.monotonic()
    for k in range(CYCLES):
        cycle(k)
        assert time.monotonic() - started < 120, f"only {k} cycles in 120 s"
    elapsed = time.monotonic() - started
    time.sleep(0.5)  # let the server finish closing the last connections
    fds_after, rss_after = _open_fds(pid), _rss_bytes(pid)
    assert fds_after - fds_before <= FD_GROWTH_LIMIT, (fds_before, fds_after)
    assert rss_after - rss_before < CYCLE_RSS_GROWTH_LIMIT, (rss_before, rss_after)
    metrics = httpx.get(server.url + "/metrics").text
    assert "trajpred_open_streams 0.0" in metrics and "trajpred_stream_tracks 0.0" in metrics
    print(
        f"\n{CYCLES} connect/disconnect cycles in {elapsed:.1f} s: fds {fds_before} -> {fds_after}, "
        f"RSS {rss_before / 2**20:.1f} -> {rss_after / 2**20:.1f} MiB"
    )
