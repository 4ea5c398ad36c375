"""`trajpred compose`: one model directory from scene networks and lone networks (training.compose)."""

from __future__ import annotations

import argparse

from training.model_dir import add_out_options


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--scene", required=True, help="model directory whose networks see the surroundings (they predict scenes)"
    )
    parser.add_argument(
        "--lone",
        required=True,
        help="model directory whose networks see no surroundings (they predict the tracks whose surroundings "
        "are unknown: a single-track request without context)",
    )
    add_out_options(parser)


def run(args: argparse.Namespace) -> int:
    from training.compose import compose
    from training.model_dir import choose_out_dir, code_revision

    revision = code_revision()
    out_dir = choose_out_dir(args.out, args.force, args.allow_dirty, revision)
    print(compose(args.scene, args.lone, out_dir, revision, args.command_line))
    return 0
