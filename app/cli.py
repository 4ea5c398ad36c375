"""`trajpred` command line: one entry point, one module per subcommand.

Each subcommand module exposes `configure(parser)` (cheap: argparse only) and `run(args) -> int`
(imports its heavy dependencies itself). Training subcommands live in `training/` and need the
`train` extra; the service never imports them, this dispatcher only names them.

Expected failures (missing or bad files, bad options, a missing tool) are reported by `main` in
one place, as one line `trajpred <command>: <message>` on standard error with exit status 2, so
that standard output carries only results and can be piped. Anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import shlex
import sys

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("app.cli_serve", "run the prediction service"),
    "synth": ("training.synth.cli", "simulate the SUMO I-80 twin and write NGSIM-format files"),
    "dataset": ("training.data.cli", "build labelled windows and statistics from NGSIM files or highD recordings"),
    "compare": ("training.data.cli_compare", "driving statistics of recordings, and of two sets side by side"),
    "train": ("training.cli_train", "train both LSTMs, export them to ONNX, evaluate"),
    "spread": ("training.cli_spread", "copy a model, adding per-step spreads (how sure), fitted on its own data"),
    "compose": ("training.cli_compose", "one model from scene networks and lone networks (for tracks seen alone)"),
    "evaluate": ("training.cli_evaluate", "evaluate a model and the baselines on held-out vehicles"),
    "bench": ("benchmarks.cli", "benchmark the service against a naive baseline on 2 cores"),
    "replay": ("replay.cli", "replay a recording through a running service and watch it live in a browser"),
    "ros": ("ros_bridge.cli", "a ROS 2 node: Autoware TrackedObjects in, PredictedObjects out (`ros setup` first)"),
    "bag": ("ros_bridge.cli_bag", "recordings as Autoware TrackedObjects bags, and TrackedObjects predicted into bags"),
}

OPTIONAL_MODULES: frozenset[str] = frozenset(
    {"torch", "onnx", "onnxscript", "sumo", "libsumo", "sumolib", "tqdm", "matplotlib", "sklearn"}
)
"""Top-level modules of the `train` extra's packages (pyproject.toml; eclipse-sumo's is `sumo`,
scikit-learn's `sklearn`). A subcommand whose import misses one of them is left out: that part is
not installed here."""

OPTIONAL_PACKAGES: frozenset[str] = frozenset({"training", "benchmarks", "replay", "ros_bridge"})
"""The project's own packages that an install may leave out whole (the serving image has app/ alone).
Only the package itself missing counts; a missing module inside it is a bug and is raised."""

EXPECTED_ERRORS: tuple[type[BaseException], ...] = (OSError, ValueError)
"""What a subcommand raises for bad input or a broken set-up, with a message that says which and
why: OSError covers missing files and tools (training.synth.tools.MissingToolError is a
FileNotFoundError), ValueError the readers' and checks' errors (ManifestError, NgsimFormatError,
RoadGeometryError, ...). A SystemExit with a message string is reported the same way."""


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = argparse.ArgumentParser(prog="trajpred", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    modules: dict[str, object] = {}
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            missing = exc.name or ""
            if missing.partition(".")[0] in OPTIONAL_MODULES or missing in OPTIONAL_PACKAGES:
                continue  # that part of the project is not installed here (no train extra, no training/)
            raise  # a module of the project itself, or a dependency every install has: a bug
        modules[name] = module
        module.configure(sub.add_parser(name, help=help_text, description=help_text))
    return parser, modules


def _one_line(message: str, command: str) -> str:
    """message on one line, without a `trajpred <command>: ` prefix of its own."""
    line = "; ".join(part.strip() for part in message.splitlines() if part.strip())
    return line.removeprefix(f"trajpred {command}: ")


def main(argv: list[str] | None = None) -> int:
    parser, modules = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    # The command as the caller gave it, shell-quoted, for what a run records (a model's manifest
    # and report): rebuilt from sys.argv it would lose quoting and ignore a main([...]) caller.
    args.command_line = shlex.join(["trajpred", *argv])
    try:
        return int(modules[args.command].run(args) or 0)
    except BrokenPipeError:
        # stdout was piped into a reader that stopped (`| head`): nothing left to report. Python
        # would complain again when it flushes stdout at exit, so stdout goes to /dev/null first.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except EXPECTED_ERRORS as exc:
        message = str(exc)
    except SystemExit as exc:
        if not isinstance(exc.code, str):
            raise  # an exit status (argparse's 2 after its usage line, or a subcommand's own)
        message = exc.code
    print(f"trajpred {args.command}: {_one_line(message, args.command)}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
