"""`trajpred serve`: the prediction service on uvicorn.

Every option is made from a field of app.settings.Settings (and so is an environment variable
TRAJPRED_<NAME>): its name, type, description and default come from there, so a setting is described
once. An option given on the command line wins over the environment. Making them imports
pydantic-settings, which the dispatcher pays on every `trajpred` start since it builds every
subcommand's parser; the service's own modules are imported only by `run`.

With `processes` 1 this process is the server, as it always was. With more, it becomes their
supervisor (app/processes.py): it binds the port, loads the code once and forks the server
processes, each of which runs `serve` on its own socket.
"""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import types
import typing
from pathlib import Path
from types import FrameType

from pydantic import SecretStr

from app.settings import Settings, default_text, env_name, meaning, option_name

_OPTION_TYPES: dict[object, type] = {int: int, float: float, str: str, Path: str, SecretStr: str}
"""The argparse type of a field's type: numbers are parsed here, the rest is given to Settings as
text, which makes paths, secrets, lists and choices of it (and names the setting if it is bad)."""


def _option_type(name: str) -> type:
    """The argparse type of a setting; a type without a clear command-line form is an error."""
    annotation = Settings.model_fields[name].annotation
    kinds = [annotation]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        kinds = [kind for kind in typing.get_args(annotation) if kind is not type(None)]
    if len(kinds) == 1:
        (kind,) = kinds
        if typing.get_origin(kind) in (typing.Literal, list):
            return str  # a choice, or a comma-separated list: Settings reads the text
        if kind in _OPTION_TYPES:
            return _OPTION_TYPES[kind]
    raise TypeError(f"Settings.{name}: no command-line option for a {annotation} (a flag, say, wants one of its own)")


def _help(name: str) -> str:
    # argparse formats help with %: a literal one is doubled.
    return f"{meaning(name)} Default: {default_text(name)}. [env {env_name(name)}]".replace("%", "%%")


OPTIONS: tuple[tuple[str, type, str], ...] = tuple(
    (name, _option_type(name), _help(name)) for name in Settings.model_fields
)
"""(Settings field, argparse type, help) of each option, in the fields' order."""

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
        parser.add_argument(option_name(name), dest=name, type=kind, default=None, help=help_text)


def _problems(exc) -> str:
    """A settings ValidationError in one line: each bad setting, where it is set, and why."""
    problems = []
    for error in exc.errors():
        name = ".".join(str(part) for part in error["loc"])
        where = f"{name} ({option_name(name)} or {env_name(name)}): " if name else ""
        problems.append(f"{where}{error['msg']}, got {error['input']!r}" if name else error["msg"])
    return "; ".join(problems)


def run(args: argparse.Namespace) -> int:
    """Starts the service and blocks until it is stopped (SIGINT / SIGTERM); returns the exit code."""
    from pydantic import ValidationError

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
        # permessage-deflate off: compressing a large answer on the event loop takes a good part of
        # a 10 Hz frame (docs/PERFORMANCE.md, "The numbers behind the defaults"), and the answers are
        # meant for a nearby host.
        ws_per_message_deflate=False,
        lifespan="on",
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
    )
    server = uvicorn.Server(config)
    # The objects made so far (modules, the app) live as long as the process. Frozen, the
    # collector no longer walks them: a full collection holds the GIL, and so every request and
    # stream, for as long as it walks, which freezing cuts by an order of magnitude
    # (docs/PERFORMANCE.md, "Kept").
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
