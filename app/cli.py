"""`trajpred` command line: one entry point, one module per subcommand.

Each subcommand module exposes `configure(parser)` (cheap: argparse only) and `run(args) -> int`
(imports its heavy dependencies itself). Training subcommands live in `training/` and need the
`train` extra; the service never imports them, this dispatcher only names them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "serve": ("app.cli_serve", "run the prediction service"),
    "synth": ("training.synth.cli", "simulate the SUMO I-80 twin and write NGSIM-format files"),
    "dataset": ("training.data.cli", "build labelled windows and statistics from NGSIM files"),
    "train": ("training.cli_train", "train both LSTMs, export them to ONNX, evaluate"),
    "evaluate": ("training.cli_evaluate", "evaluate a model and the baselines on held-out vehicles"),
    "bench": ("benchmarks.cli", "benchmark the service against a naive baseline on 2 cores"),
}


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, object]]:
    parser = argparse.ArgumentParser(prog="trajpred", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    modules: dict[str, object] = {}
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError:
            continue  # that part of the project is not installed here (e.g. no training extra)
        modules[name] = module
        module.configure(sub.add_parser(name, help=help_text, description=help_text))
    return parser, modules


def main(argv: list[str] | None = None) -> int:
    parser, modules = build_parser()
    args = parser.parse_args(argv)
    return int(modules[args.command].run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
