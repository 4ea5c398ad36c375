"""Several server processes on one port: a supervisor that binds, forks, watches and drains.

With `processes` > 1 (app/settings.py), `trajpred serve` becomes a supervisor:

1. It enables Prometheus' multiprocess mode on a fresh directory (`ProcessGroup.create`) before
   anything creates a metric, and maps a small block of memory shared with every child (the
   host's requests in flight, each process's readiness, each process's stream work: stream
   frames are served first across the host, app/batcher.py).
2. It opens one listening socket per process on the same port with SO_REUSEPORT
   (`listen_sockets`), so the kernel spreads new connections evenly over the processes' own
   accept queues. A single shared socket would let whichever event loop wakes first accept a
   whole burst (uvloop accepts in a loop), so the 32 connections a client pool opens at once could
   land mostly on one process; each stream is one long-lived connection, so where it lands is
   where it stays. The supervisor keeps every socket open, so the connections waiting in a dead
   child's queue wait for its replacement instead of being reset.
3. It imports the service's modules once (`preload`), freezes them out of the collector, and
   forks the children: the imported code and data (FastAPI, pydantic, numpy, ONNX Runtime, the
   app's modules: most of one process's memory) stay shared copy-on-write; each child makes its
   own app, ONNX Runtime sessions, batcher and event loop. Forking after import rather than
   starting fresh interpreters is what keeps an extra process small: docs/PERFORMANCE.md,
   "Several processes", has the measured numbers. No model is loaded before the fork: sessions
   own thread pools and arenas that must not be shared, and the model is small beside the
   modules.
4. It waits for signals (`Supervisor.run`). SIGTERM or SIGINT: it closes its copies of the
   sockets, sends SIGTERM to every child (each drains as a single server does: running requests
   finish, streams close) and exits 0 once all of them exited 0, 1 otherwise or if one outlives
   the drain. A child that dies unasked is logged and restarted in its place, as gunicorn and
   uvicorn's own workers do, so one crash (say, an out-of-memory kill) costs its connections and
   not the host's service; a child dying RESTART_LIMIT times within RESTART_WINDOW_S (it cannot
   start, say) stops the whole service with exit code 1, so an orchestrator sees a failure
   rather than a service quietly running short of processes.

The supervisor runs no event loop and no threads: signals are blocked and taken one at a time
with sigtimedwait, and fork happens with only the main thread alive.
"""

from __future__ import annotations

import gc
import importlib
import logging
import mmap
import os
import shutil
import signal
import socket
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path

logger = logging.getLogger("trajpred.processes")

PRELOAD = (
    "app.service",
    "uvicorn",
    "uvicorn.loops.auto",
    "uvicorn.loops.uvloop",
    "uvloop",
    "uvicorn.protocols.http.auto",
    "uvicorn.protocols.websockets.auto",
    "uvicorn.lifespan.on",
)
"""Modules imported once by the supervisor and shared by every child (missing ones are skipped)."""

RESTART_LIMIT = 5
RESTART_WINDOW_S = 60.0
"""A child dying this many times within this many seconds stops the whole service (exit 1)."""

DRAIN_MARGIN_S = 10.0
"""How much longer than a child's own graceful shutdown the supervisor waits before SIGKILL."""

SLOT = 8  # bytes of one int64 in the shared block
SLOT_KINDS = 3  # int64 per process: requests in flight, ready, stream tracks
SHARED_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGCHLD)


def metrics_directory() -> Path:
    """A fresh directory for prometheus_client's per-process files.

    Inside PROMETHEUS_MULTIPROC_DIR if the user set one, else /dev/shm (memory; writable in
    containers with a read-only root, Kubernetes pods included), else the temporary directory.
    Always a new one: files left by an earlier run would be counted again."""
    given = os.environ.get("PROMETHEUS_MULTIPROC_DIR")
    candidates = [Path(given)] if given else [Path("/dev/shm"), Path(tempfile.gettempdir())]
    for parent in candidates:
        try:
            made = Path(tempfile.mkdtemp(prefix=f"{METRICS_PREFIX}{os.getpid()}-", dir=parent))
        except OSError:
            continue
        remove_orphaned_metrics(parent)
        return made
    raise OSError(f"no writable directory for the metrics of several processes among {candidates}")


METRICS_PREFIX = "trajpred-metrics-"
"""Metrics directories are named <prefix><supervisor pid>-<random>."""


def remove_orphaned_metrics(parent: Path) -> list[Path]:
    """Removes the metrics directories in `parent` whose supervisor is no longer alive (one killed
    by SIGKILL cannot clean up, and a pod's memory-backed emptyDir outlives container restarts);
    returns them. A directory of a live process, or one not named by us, is left alone."""
    removed = []
    for path in parent.glob(f"{METRICS_PREFIX}*-*"):
        pid_text = path.name[len(METRICS_PREFIX) :].split("-", 1)[0]
        if not pid_text.isdigit() or not path.is_dir() or _alive(int(pid_text)):
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(path)
    return removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def enable_multiprocess_metrics(directory: Path) -> None:
    """Puts prometheus_client into multiprocess mode on `directory`, for this process and its
    children. The library chooses its value class from PROMETHEUS_MULTIPROC_DIR when it is first
    imported; if it was imported already (nothing of ours has made a metric yet), its choice is
    made again here."""
    os.environ["PROMETHEUS_MULTIPROC_DIR"] = str(directory)
    values = sys.modules.get("prometheus_client.values")
    if values is not None and not getattr(values.ValueClass, "_multiprocess", False):
        values.ValueClass = values.MultiProcessValue()


class ProcessGroup:
    """What the server processes of one host share, made by the supervisor before it forks.

    The shared block holds three int64 per process, each written by its own process only (so no
    lock): its POST /v1/predict requests in flight, whether it is ready, and its tracks of stream
    frames queued or being predicted. Any process reads the sums. An aligned 8-byte store is
    atomic on the platforms served, so a reader sees a recent value, never a torn one.
    """

    def __init__(self, count: int, metrics_dir: Path | None):
        self.count = count
        self.metrics_dir = metrics_dir
        # Anonymous and MAP_SHARED (mmap's default): the same pages in every forked child.
        self._block = mmap.mmap(-1, SLOT_KINDS * count * SLOT)
        self._slots = memoryview(self._block).cast("q")
        self.index: int | None = None  # which process this is; set in each child

    @classmethod
    def create(cls, count: int) -> ProcessGroup:
        """A group of `count` processes with multiprocess metrics on a fresh directory."""
        directory = metrics_directory()
        enable_multiprocess_metrics(directory)
        return cls(count, directory)

    def close(self) -> None:
        """Removes the metrics directory (the supervisor, at exit)."""
        if self.metrics_dir is not None:
            shutil.rmtree(self.metrics_dir, ignore_errors=True)

    # Requests in flight on the host (app/admission.py)

    def enter(self) -> None:
        assert self.index is not None, "not a member process"
        self._slots[self.index] += 1

    def leave(self) -> None:
        assert self.index is not None, "not a member process"
        self._slots[self.index] -= 1

    def in_flight(self) -> int:
        """POST /v1/predict requests in flight in all the host's processes."""
        return sum(self._slots[: self.count])

    # Readiness (GET /readyz answers for the host)

    def set_ready(self, ready: bool) -> None:
        assert self.index is not None, "not a member process"
        self._slots[self.count + self.index] = 1 if ready else 0

    def ready_count(self) -> int:
        """Processes serving a model now."""
        return sum(self._slots[self.count : 2 * self.count])

    # Stream work (app/batcher.py: REST work waits while another process predicts stream frames)

    def set_stream_tracks(self, tracks: int) -> None:
        """This process's tracks of stream frames queued or being predicted."""
        assert self.index is not None, "not a member process"
        self._slots[2 * self.count + self.index] = tracks

    def stream_tracks_elsewhere(self) -> int:
        """Tracks of stream frames queued or being predicted in the host's other processes."""
        assert self.index is not None, "not a member process"
        start = 2 * self.count
        return sum(self._slots[start : start + self.count]) - self._slots[start + self.index]

    def reset(self, index: int) -> None:
        """Clears a dead process's slots before its replacement starts."""
        for kind in range(SLOT_KINDS):
            self._slots[kind * self.count + index] = 0


def _family(host: str) -> socket.AddressFamily:
    return socket.AF_INET6 if ":" in host else socket.AF_INET


def listen_sockets(host: str, port: int, count: int, backlog: int = 2048) -> list[socket.socket]:
    """`count` listening sockets on one (host, port) with SO_REUSEPORT; port 0 picks a free one.

    SO_REUSEPORT would also let another process of the same user join the port and take a share
    of its connections. So a fixed port is first bound without it: if anything listens there
    already (another service left running), this fails as a single server's bind would."""
    family = _family(host)
    if port != 0:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((host, port))  # OSError (address in use) if something listens
    sockets: list[socket.socket] = []
    try:
        for _ in range(count):
            sock = socket.socket(family, socket.SOCK_STREAM)
            sockets.append(sock)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
            sock.bind((host, port))
            port = sock.getsockname()[1]  # port 0: the others join the one the first got
            sock.listen(backlog)
    except OSError:
        for sock in sockets:
            sock.close()
        raise
    return sockets


def preload(modules: Sequence[str] = PRELOAD) -> None:
    """Imports what every child needs, then freezes it out of the cyclic collector: a collection
    writes to every object it walks, which would copy the shared pages into each child."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:
            pass  # e.g. no uvloop on this platform: uvicorn falls back on its own
    gc.collect()
    gc.freeze()


ServeFn = Callable[[ProcessGroup, socket.socket], int]
"""Runs one server process on its listening socket until it is stopped; returns its exit code."""


class Supervisor:
    """Forks one child per socket, restarts the ones that die, drains them all on SIGTERM."""

    def __init__(self, group: ProcessGroup, sockets: Sequence[socket.socket], serve: ServeFn, drain_s: float):
        self.group = group
        self.sockets = list(sockets)
        self.serve = serve
        self.drain_s = drain_s  # a child's own graceful shutdown, s
        self.children: dict[int, int] = {}  # pid -> process index
        self.deaths: deque[float] = deque()  # time.monotonic() of recent unasked deaths
        self.failed = False

    def run(self) -> int:
        """Serves until SIGTERM / SIGINT (exit 0 after a clean drain) or too many deaths (1)."""
        previous_mask = signal.pthread_sigmask(signal.SIG_BLOCK, SHARED_SIGNALS)
        try:
            for index in range(len(self.sockets)):
                self._fork(index, previous_mask)
            logger.info(
                "serving on %s with %d processes (pids %s)",
                _address(self.sockets[0]),
                len(self.children),
                " ".join(str(pid) for pid in self.children),
            )
            while True:
                info = signal.sigtimedwait(SHARED_SIGNALS, 1.0)
                if info is None:
                    continue
                if info.si_signo == signal.SIGCHLD:
                    if not self._reap_and_restart(previous_mask):
                        break  # too many deaths: stop
                    continue
                logger.info("received %s: stopping %d server processes", signal.Signals(info.si_signo).name, len(self))
                break
            return self._drain()
        finally:
            for sock in self.sockets:
                sock.close()
            signal.pthread_sigmask(signal.SIG_SETMASK, previous_mask)

    def __len__(self) -> int:
        return len(self.children)

    def _fork(self, index: int, child_mask: set) -> None:
        self.group.reset(index)
        sys.stdout.flush()
        sys.stderr.flush()
        parent = os.getpid()
        pid = os.fork()
        if pid == 0:  # the child: never returns into the supervisor's code
            self._child(index, parent, child_mask)
        self.children[pid] = index

    def _child(self, index: int, parent: int, child_mask: set) -> None:
        code = 1
        try:
            signal.signal(signal.SIGCHLD, signal.SIG_DFL)
            # Stopped before its server runs (which installs the drain's handlers): nothing to drain.
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, _exit_now)
            signal.pthread_sigmask(signal.SIG_SETMASK, child_mask)
            os.setpgid(0, 0)  # a terminal's Ctrl-C reaches the supervisor alone, which drains in order
            _die_with(parent)
            mine = self.sockets[index]
            for sock in self.sockets:
                if sock is not mine:
                    sock.close()
            self.group.index = index
            code = self.serve(self.group, mine)
        except SystemExit as exc:  # None is sys.exit()'s success; a message is a failure
            code = 0 if exc.code is None else exc.code if isinstance(exc.code, int) else 1
        except BaseException:  # noqa: B036 - the child's last word, whatever ended it
            logger.exception("server process %d failed", index)
        finally:
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)

    def _reap(self) -> list[tuple[int, int, int]]:
        """(pid, index, exit code or -signal) of every child that has ended."""
        ended = []
        while self.children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            index = self.children.pop(pid, None)
            if index is None:
                continue
            ended.append((pid, index, os.waitstatus_to_exitcode(status)))
            if self.group.metrics_dir is not None:
                from prometheus_client import multiprocess

                # Its live gauges (queue, streams, readiness) leave the sums; its counts stay.
                multiprocess.mark_process_dead(pid, str(self.group.metrics_dir))
        return ended

    def _reap_and_restart(self, child_mask: set) -> bool:
        """Restarts every child that died; False once they die too often (the service stops)."""
        now = time.monotonic()
        for pid, index, code in self._reap():
            self.deaths.append(now)
            while self.deaths and now - self.deaths[0] > RESTART_WINDOW_S:
                self.deaths.popleft()
            how = f"exit code {code}" if code >= 0 else f"signal {signal.Signals(-code).name}"
            if len(self.deaths) >= RESTART_LIMIT:
                logger.error(
                    "server process %d (pid %d) died (%s), %d deaths within %.0f s: stopping the service",
                    index,
                    pid,
                    how,
                    len(self.deaths),
                    RESTART_WINDOW_S,
                )
                self.failed = True
                return False
            logger.error("server process %d (pid %d) died (%s): starting another", index, pid, how)
            self._fork(index, child_mask)
        return True

    def _drain(self) -> int:
        """SIGTERM to every child, wait for them, SIGKILL what outlives the drain; the exit code."""
        for sock in self.sockets:
            sock.close()  # new connections now go to the children's copies until they close them
        for pid in self.children:
            _signal(pid, signal.SIGTERM)
        codes: list[int] = []
        deadline = time.monotonic() + self.drain_s + DRAIN_MARGIN_S
        while self.children and time.monotonic() < deadline:
            codes += [code for _, _, code in self._reap()]
            if not self.children:
                break
            info = signal.sigtimedwait(SHARED_SIGNALS, 0.2)
            if info is not None and info.si_signo == signal.SIGINT:
                for pid in self.children:  # a second Ctrl-C: as uvicorn's, quit without waiting
                    _signal(pid, signal.SIGINT)
        if self.children:
            logger.error("server processes %s outlived the drain: killed", sorted(self.children))
            for pid in self.children:
                _signal(pid, signal.SIGKILL)
            while self.children:
                try:
                    pid, _ = os.waitpid(-1, 0)
                except ChildProcessError:
                    break
                self.children.pop(pid, None)
            return 1
        unclean = [code for code in codes if code != 0]
        if unclean:
            logger.error("server processes ended with exit codes %s", unclean)
        return 1 if self.failed or unclean else 0


def _exit_now(signum: int, frame: object) -> None:
    raise SystemExit(0)


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass  # already gone: reaped on the next pass


def _address(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def _die_with(parent: int) -> None:
    """SIGTERM this child when the supervisor dies (even by SIGKILL): no server outlives it."""
    try:
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)
    except (OSError, AttributeError):
        return  # not Linux
    if os.getppid() != parent:  # it died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)
