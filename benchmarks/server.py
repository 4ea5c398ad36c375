"""A server under test as a child process: pinned to cores, ready-checked, measured, stopped.

Linux only (taskset or sched_setaffinity, /proc). Everything it talks to is 127.0.0.1.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from collections.abc import Sequence
from pathlib import Path

CLOCK_TICKS_PER_S = os.sysconf("SC_CLK_TCK")
DEFAULT_CORES = (0, 1)


class ServerError(RuntimeError):
    """The server process died, never became ready, or could not be measured."""


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def usable_cores(wanted: Sequence[int] = DEFAULT_CORES) -> tuple[int, ...]:
    """The wanted cores this process may run on (all of them on a 2-core machine), else the first
    len(wanted) cores it may use, so the bench still runs where cores 0 and 1 are not ours."""
    allowed = sorted(os.sched_getaffinity(0))
    chosen = [c for c in wanted if c in allowed]
    if len(chosen) < len(wanted):
        chosen = allowed[: len(wanted)]
    return tuple(chosen)


def service_command(model_dir: Path, port: int, processes: int | None = None) -> list[str]:
    """`trajpred serve` on model_dir with its default settings (the console script's entry point);
    processes: its --processes (default: the service's own, one per core it may use)."""
    command = [sys.executable, "-m", "app.cli", "serve", "--model-dir", str(model_dir), "--port", str(port)]
    return command if processes is None else [*command, "--processes", str(processes)]


def baseline_command(model_dir: Path, port: int) -> list[str]:
    """The naive baseline (benchmarks/naive_app.py) on model_dir."""
    return [sys.executable, "-m", "benchmarks.naive_app", "--model-dir", str(model_dir), "--port", str(port)]


def service_process(model_dir: Path, log_prefix: str) -> ServerProcess:
    """`trajpred serve` on model_dir with its defaults, on a free port, pinned to the usable cores,
    logging into a fresh temporary directory; not started yet."""
    port = free_port()
    log = Path(tempfile.mkdtemp(prefix=log_prefix)) / "server.log"
    return ServerProcess("service", service_command(model_dir, port), port, log, usable_cores())


class ServerProcess:
    """One server: `start()` pins it to `cores` from its first instruction (None: not pinned, as
    in the tests), `wait_ready()` polls /readyz, `peak_rss_bytes()` reads VmHWM, `stop()` sends
    SIGTERM (SIGKILL after a timeout). The tests' real-server fixtures use it too.

    A server of several processes (`trajpred serve --processes N`: a supervisor and its children)
    is measured whole: memory, CPU time and file descriptors are summed over `pids()`."""

    def __init__(
        self, name: str, command: Sequence[str], port: int, log_path: Path, cores: Sequence[int] | None = None
    ):
        self.name = name
        self.command = list(command)
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.log_path = Path(log_path)
        self.cores = tuple(cores) if cores is not None else None
        self.process: subprocess.Popen | None = None
        self._log = None

    @property
    def pid(self) -> int:
        assert self.process is not None, "not started"
        return self.process.pid

    def start(self) -> None:
        cores = self.cores
        taskset = shutil.which("taskset") if cores is not None else None
        command = self.command
        if taskset and cores is not None:
            # taskset sets the mask and then execs the server, so the pid is the server's and every
            # thread it ever starts (uvicorn, inference workers, ORT) inherits the mask.
            command = [taskset, "-c", ",".join(str(c) for c in cores), *self.command]

        def preexec() -> None:
            _die_with_parent()
            if cores is not None and not taskset:
                os.sched_setaffinity(0, cores)

        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = self.log_path.open("w")
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.process = subprocess.Popen(
            command, stdout=self._log, stderr=subprocess.STDOUT, env=env, preexec_fn=preexec, cwd=Path.cwd()
        )

    def wait_ready(self, timeout_s: float = 120.0, path: str = "/readyz") -> None:
        """Returns once GET `path` answers 200; raises ServerError with the log otherwise."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process is None or self.process.poll() is not None:
                raise ServerError(f"{self.name} exited before it was ready:\n{self.log_tail()}")
            try:
                with urllib.request.urlopen(self.url + path, timeout=1.0) as r:
                    if r.status == 200:
                        return
            except (urllib.error.URLError, ConnectionError, TimeoutError, OSError):
                pass  # not listening yet, or 503 while the model loads
            time.sleep(0.1)
        raise ServerError(f"{self.name} not ready within {timeout_s} s:\n{self.log_tail()}")

    def pids(self) -> list[int]:
        """The server's pid, then its child processes' (the server processes under a supervisor)."""
        try:
            children = Path(f"/proc/{self.pid}/task/{self.pid}/children").read_text().split()
        except OSError:
            children = []
        return [self.pid, *(int(c) for c in children)]

    def _status_field(self, key: str, pid: int | None = None) -> str:
        pid = self.pid if pid is None else pid
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return line.split(":", 1)[1].strip()
        raise ServerError(f"/proc/{pid}/status has no {key}")

    def _status_bytes(self, key: str) -> int:
        """The sum of a /proc/PID/status field in kB over every process of the server, bytes."""
        total = 0
        for pid in self.pids():
            try:
                value, unit = self._status_field(key, pid).split()
            except (OSError, ServerError):
                continue  # a child that just ended
            assert unit == "kB", unit
            total += int(value) * 1024
        return total

    def peak_rss_bytes(self) -> int:
        """Peak resident set size so far (VmHWM), bytes; with several processes the sum of their
        peaks: an upper bound, as the peaks need not coincide and shared pages count in each."""
        return self._status_bytes("VmHWM")

    def rss_bytes(self) -> int:
        """Resident set size now (VmRSS, summed over the server's processes), bytes."""
        return self._status_bytes("VmRSS")

    def pss_bytes(self) -> int:
        """Proportional set size now, summed over the server's processes, bytes: each page shared
        by k processes counts 1/k in each, so the sum is the memory the server occupies."""
        total = 0
        for pid in self.pids():
            try:
                text = Path(f"/proc/{pid}/smaps_rollup").read_text()
            except OSError:
                continue
            for line in text.splitlines():
                if line.startswith("Pss:"):
                    total += int(line.split()[1]) * 1024
                    break
        return total

    def open_fds(self) -> int:
        """File descriptors the server's processes hold open now, summed."""
        total = 0
        for pid in self.pids():
            try:
                total += len(os.listdir(f"/proc/{pid}/fd"))
            except OSError:
                continue
        return total

    def allowed_cpus(self) -> str:
        """The cores the kernel lets the server run on, e.g. "0-1" (proof of the pinning)."""
        return self._status_field("Cpus_allowed_list")

    def cpu_seconds(self) -> float:
        """User + system CPU time of all the server's threads so far, in all its processes, s."""
        total = 0
        for pid in self.pids():
            try:
                stat = Path(f"/proc/{pid}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "; comm may hold spaces
            total += int(fields[11]) + int(fields[12])
        return total / CLOCK_TICKS_PER_S

    def processes(self) -> int:
        """Server processes serving the port: `trajpred_processes` on /metrics, or 1 for a server
        without it (the naive baseline)."""
        try:
            with urllib.request.urlopen(self.url + "/metrics", timeout=5.0) as r:
                text = r.read().decode()
        except (urllib.error.URLError, ConnectionError, TimeoutError, OSError):
            return 1
        for line in text.splitlines():
            if line.startswith("trajpred_processes "):
                return int(float(line.split()[1]))
        return 1

    def wait_idle(self, max_s: float = 15.0, window_s: float = 0.25, busy_fraction: float = 0.05) -> float:
        """Waits until the server uses under busy_fraction of a core over window_s (a backlog from
        the previous scenario is worked off), at most max_s; returns the time waited, s."""
        started = time.monotonic()
        while time.monotonic() - started < max_s:
            before = self.cpu_seconds()
            time.sleep(window_s)
            if self.cpu_seconds() - before < busy_fraction * window_s:
                break
        return time.monotonic() - started

    def stop(self, timeout_s: float = 20.0) -> int | None:
        """SIGTERM (graceful), SIGKILL if it does not exit in timeout_s; returns the exit code."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self._log is not None:
            self._log.close()
        return self.process.returncode

    def log_tail(self, lines: int | None = 40) -> str:
        """The last `lines` lines of the server's output (None: all of it)."""
        if self._log is not None and not self._log.closed:
            self._log.flush()
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return "(no log)"
        return text if lines is None else "\n".join(text.splitlines()[-lines:])

    def __enter__(self) -> ServerProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it when the bench dies, so no server outlives a killed run."""
    try:
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass  # not Linux: the context manager still stops the server on any exception


def machine_cpu_busy_seconds() -> float:
    """CPU time spent not idle by all cores since boot, s (/proc/stat)."""
    with open("/proc/stat") as f:
        values = [int(v) for v in f.readline().split()[1:]]
    user, nice, system, _idle, _iowait, irq, softirq, steal = values[:8]
    return (user + nice + system + irq + softirq + steal) / CLOCK_TICKS_PER_S
