"""A real `trajpred serve` child process, for the tests that need one (HTTP on a socket, WebSocket
clients, signals, several processes): one definition instead of a copy per test module."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from benchmarks.server import ServerProcess, free_port, service_command


class Server(ServerProcess):
    """`trajpred serve` on model_dir on a free loopback port, started at once; benchmarks.server does
    the work (start, readiness, stop, a child that dies with the test run).

    processes: its --processes (None: the service's default, one per usable core); options: more
    command-line options."""

    def __init__(self, model_dir: Path, log_path: Path, *options: str, processes: int | None = None):
        port = free_port()
        super().__init__("trajpred serve", [*service_command(model_dir, port, processes), *options], port, log_path)
        self.start()

    def output(self) -> str:
        """Everything the server printed so far."""
        return self.log_tail(lines=None)


@contextmanager
def serving(model_dir: Path, log_path: Path, *options: str, processes: int | None = None) -> Iterator[Server]:
    """A ready Server for the duration of the block, stopped after it (also on failure)."""
    server = Server(model_dir, log_path, *options, processes=processes)
    try:
        server.wait_ready()
        yield server
    finally:
        server.stop()
