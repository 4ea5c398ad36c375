"""`trajpred serve`: the prediction service on uvicorn.

Every option mirrors a field of app.settings.Settings (and so an environment variable
TRAJPRED_<NAME>); an option given on the command line wins over the environment. `configure`
stays cheap (argparse only) because the dispatcher builds every subcommand's parser at start-up.

With `processes` 1 this process is the server, as it always was. With more, it becomes their
supervisor (app/processes.py): it binds the port, loads the code once and forks the server
processes, each of which runs `serve` on its own socket.
"""

from __future__ import annotations

import argparse
import gc
import logging
import signal
from types import FrameType

# (Settings field, argparse type, help). tests/service/test_config.py checks this mirrors Settings.
OPTIONS: tuple[tuple[str, type, str], ...] = (
    ("model_dir", str, "model directory to serve (default: newest version in the model store)"),
    ("model_store", str, "model repository <name>/<version>/ (default: the repository's model_store/)"),
    ("model_name", str, "model name in the store, if it holds several"),
    ("model_version", str, "model version in the store (default: newest)"),
    ("intra_op_threads", int, "ONNX Runtime intra-op threads per call (default 1)"),
    ("inter_op_threads", int, "ONNX Runtime inter-op threads (default 1)"),
    ("workers", int, "inference worker threads per server process (default 2)"),
    ("processes", int, "server processes sharing the port (default: one per core this process may use; 1: no fork)"),
    ("max_batch_tracks", int, "most tracks per inference call (default 16)"),
    ("max_wait_ms", float, "longest a track waits for its batch to fill, ms (default 0: take what is queued)"),
    ("queue_limit_tracks", int, "queued tracks beyond which requests get 503 (default 4096)"),
    ("max_queue_wait_ms", float, "refuse new work while the queue holds over this much work, ms (default 250; 0: off)"),
    ("inline_max_tracks", int, "a lone request of at most this many tracks runs on the event loop (default 4; 0: off)"),
    ("retry_after_s", int, "Retry-After of 503 answers, s (default 1)"),
    ("max_in_flight_requests", int, "POST /v1/predict requests in flight beyond which 503 comes unread (default 128)"),
    ("max_tracks_per_request", int, "tracks per POST /v1/predict (default 1024)"),
    ("max_body_bytes", int, "largest request body, bytes (default 4 MiB)"),
    ("max_ws_message_bytes", int, "largest WebSocket message answered normally, bytes (default 1 MiB)"),
    ("max_tracks_per_stream", int, "tracks one WebSocket connection may follow (default 1024)"),
    ("stream_track_timeout_s", float, "drop a stream track unseen this long, frame time s (default 1)"),
    ("host", str, "address to listen on (default 127.0.0.1)"),
    ("port", int, "TCP port (default 8000)"),
    ("log_level", str, "critical, error, warning, info (default) or debug"),
    ("api_key", str, "require this key on /v1 and the stream (prefer the environment: argv is visible to ps)"),
    ("cors_origins", str, "comma-separated origins allowed by CORS (default: none, CORS off)"),
)

WS_HARD_LIMIT_FACTOR = 4
"""uvicorn closes a connection whose message exceeds its ws_max_size. Set it a few times above
max_ws_message_bytes, so a message somewhat over the limit gets an error message and the
connection survives; only far larger ones cost the connection."""

GRACEFUL_SHUTDOWN_S = 10
"""After SIGTERM, how long running requests may take before connections are closed."""


class _Stopped(Exception):
    """Raised by our handler when uvicorn re-raises the signal it shut down on."""


def _raise_stopped(signum: int, frame: FrameType | None) -> None:
    raise _Stopped(signum)


def configure(parser: argparse.ArgumentParser) -> None:
    """Adds one option per setting; unset options fall back to TRAJPRED_* and the defaults."""
    for name, kind, help_text in OPTIONS:
        parser.add_argument(
            "--" + name.replace("_", "-"),
            dest=name,
            type=kind,
            default=None,
            help=f"{help_text} [env TRAJPRED_{name.upper()}]",
        )


def _problems(exc) -> str:
    """A settings ValidationError in one line: each bad setting, where it is set, and why."""
    problems = []
    for error in exc.errors():
        name = ".".join(str(part) for part in error["loc"])
        where = f"{name} (--{name.replace('_', '-')} or TRAJPRED_{name.upper()}): " if name else ""
        problems.append(f"{where}{error['msg']}, got {error['input']!r}" if name else error["msg"])
    return "; ".join(problems)


def run(args: argparse.Namespace) -> int:
    """Starts the service and blocks until it is stopped (SIGINT / SIGTERM); returns the exit code."""
    from pydantic import ValidationError

    from app.settings import Settings

    given = {name: getattr(args, name) for name, _, _ in OPTIONS if getattr(args, name, None) is not None}
    try:
        settings = Settings(**given)
    except ValidationError as exc:  # reported by app/cli.py's main, in one line on stderr
        raise SystemExit(f"invalid settings: {_problems(exc)}") from exc

    log_format = "%(asctime)s %(levelname)s %(name)s: %(message)s"
    if settings.processes > 1:
        log_format = "%(asctime)s %(levelname)s [%(process)d] %(name)s: %(message)s"
    logging.basicConfig(level=settings.log_level.upper(), format=log_format)
    if settings.processes == 1:
        return serve(settings)
    return serve_processes(settings)


def serve_processes(settings) -> int:
    """settings.processes server processes on one port under a supervisor (app/processes.py)."""
    from functools import partial

    from app import processes

    # Before anything imports the service's modules: multiprocess metrics are chosen when the
    # first metric is made, and the shared block must exist before the fork.
    group = processes.ProcessGroup.create(settings.processes)
    try:
        try:
            sockets = processes.listen_sockets(settings.host, settings.port, settings.processes)
        except OSError as exc:
            raise SystemExit(f"cannot listen on {settings.host}:{settings.port}: {exc}") from exc
        processes.preload()
        supervisor = processes.Supervisor(group, sockets, partial(serve, settings), GRACEFUL_SHUTDOWN_S)
        return supervisor.run()
    finally:
        group.close()


def serve(settings, group=None, sock=None) -> int:
    """One server process until SIGINT / SIGTERM: alone (group None), or one of a group's
    processes on its listening socket. Returns the exit code."""
    import uvicorn

    from app.service import create_app

    config = uvicorn.Config(
        create_app(settings, group=group),
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level,
        # One access-log line per request costs more than a one-track prediction's networks; keep
        # it for debugging. Requests are counted on /metrics either way.
        access_log=settings.log_level == "debug",
        ws_max_size=WS_HARD_LIMIT_FACTOR * settings.max_ws_message_bytes,
        # permessage-deflate off: compressing one 200-track answer (zlib level 6) took 83 ms of the
        # event loop, nearly a whole 10 Hz frame; the answers are meant for a nearby host.
        ws_per_message_deflate=False,
        lifespan="on",
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
    )
    server = uvicorn.Server(config)
    # The objects made so far (modules, the app) live as long as the process. Frozen, the
    # collector no longer walks them: full collections under load took 22-39 ms here, holding
    # the GIL and so every request and stream, and 0.9-2.0 ms frozen (32 clients, GC callback).
    gc.collect()
    gc.freeze()
    # uvicorn shuts down gracefully on SIGTERM / SIGINT, then re-raises the signal under the handler
    # it found: with the default one the process would die by the signal (exit -15, or a
    # KeyboardInterrupt traceback). A graceful stop is a normal exit here: code 0.
    previous = {sig: signal.signal(sig, _raise_stopped) for sig in (signal.SIGTERM, signal.SIGINT)}
    stopped = False
    try:
        server.run(sockets=None if sock is None else [sock])
    except _Stopped:
        # Asked to stop: a normal exit, even if the signal came before uvicorn had started.
        stopped = True
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0 if server.started or stopped else 1
