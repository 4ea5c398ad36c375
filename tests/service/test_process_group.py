"""What the server processes of one host share: the in-flight count, readiness, the port."""

from __future__ import annotations

import asyncio
import os
import socket

import pytest

from app.admission import AdmissionMiddleware, RequestsInFlight
from app.processes import ProcessGroup, listen_sockets
from tests.service.test_admission import HeldApp, call


def in_child(work) -> int:
    """Runs work() in a forked child (no threads there: it only touches the shared block); its exit code."""
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            work()
            code = 0
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def test_a_forked_process_counts_into_the_block_the_others_read():
    group = ProcessGroup(3, metrics_dir=None)
    group.index = 0
    group.enter()

    def other_process() -> None:
        group.index = 2
        group.enter()
        group.enter()
        group.set_ready(True)

    assert in_child(other_process) == 0
    assert group.in_flight() == 3
    assert group.ready_count() == 1
    group.reset(2)  # its replacement starts from nothing
    assert (group.in_flight(), group.ready_count()) == (1, 0)
    group.leave()
    assert group.in_flight() == 0


def test_stream_work_is_published_per_process_and_read_as_the_others_sum():
    group = ProcessGroup(3, metrics_dir=None)
    group.index = 0
    group.set_stream_tracks(5)
    group.set_ready(True)

    def other_process() -> None:
        group.index = 1
        group.set_stream_tracks(200)

    assert in_child(other_process) == 0
    assert group.stream_tracks_elsewhere() == 200  # its own 5 are not "elsewhere"
    assert group.ready_count() == 1 and group.in_flight() == 0  # the other slots are untouched
    group.index = 1
    assert group.stream_tracks_elsewhere() == 5
    group.reset(1)  # a dead process's frames do not hold the others' REST work
    group.index = 0
    assert group.stream_tracks_elsewhere() == 0


class OtherProcesses:
    """A host counter whose other processes hold `others` requests."""

    def __init__(self, others: int) -> None:
        self.others, self.mine = others, 0

    def enter(self) -> None:
        self.mine += 1

    def leave(self) -> None:
        self.mine -= 1

    def in_flight(self) -> int:
        return self.others + self.mine


@pytest.mark.parametrize(("others", "status"), [(3, 503), (2, 200)])
def test_the_in_flight_limit_is_the_hosts(others, status):
    """A process with nothing in flight refuses once the other processes hold the host's limit."""

    async def main():
        inner = HeldApp()
        inner.release.set()
        host = OtherProcesses(others)
        app = AdmissionMiddleware(
            inner, max_in_flight=3, refusal=lambda: None, retry_after_s=2, in_flight=RequestsInFlight(host)
        )
        sent, read = await call(app)
        return sent, read, host.mine

    sent, read, mine_after = asyncio.run(main())
    assert sent["status"] == status
    assert mine_after == 0  # counted in and out again
    if status == 503:
        assert not read and sent["headers"][b"retry-after"] == b"2"
        assert b"3 requests in flight, limit 3" in sent["body"]


def test_sockets_share_one_port_even_when_it_is_picked():
    sockets = listen_sockets("127.0.0.1", 0, 3)
    try:
        ports = {s.getsockname()[1] for s in sockets}
        assert len(ports) == 1 and ports != {0}
        assert all(s.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT) for s in sockets)
    finally:
        for s in sockets:
            s.close()


def test_a_port_another_server_listens_on_is_refused():
    """SO_REUSEPORT alone would let a second service silently take half of the first one's port."""
    with socket.socket() as other:
        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        other.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)  # even one that allows sharing
        other.bind(("127.0.0.1", 0))
        other.listen()
        with pytest.raises(OSError):
            listen_sockets("127.0.0.1", other.getsockname()[1], 2)


def test_metrics_left_by_a_dead_supervisor_are_removed_and_a_live_ones_kept(tmp_path):
    """A supervisor killed by SIGKILL cannot remove its metrics directory; the next one does."""
    import subprocess

    from app.processes import METRICS_PREFIX, remove_orphaned_metrics

    dead = subprocess.Popen(["true"])
    dead.wait()  # reaped: its pid names no live process
    orphan = tmp_path / f"{METRICS_PREFIX}{dead.pid}-abc"
    live = tmp_path / f"{METRICS_PREFIX}{os.getpid()}-def"
    stranger = tmp_path / "someone-else"
    for path in (orphan, live, stranger):
        path.mkdir()
        (path / "counter_1.db").write_bytes(b"x")
    assert remove_orphaned_metrics(tmp_path) == [orphan]
    assert not orphan.exists() and live.exists() and stranger.exists()
