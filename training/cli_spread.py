"""`trajpred spread`: a copy of an exported model that also predicts how sure it is.

The copy keeps the model's networks and points and adds the spread head (training.spread),
fitted on the same training vehicles and calibrated on the same validation vehicles, remade from
the model's manifest; then it is evaluated on the held-out vehicles, as `trajpred train` does.
"""

from __future__ import annotations

import argparse

from training.data.sources import add_data_option
from training.model_dir import add_out_options


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="model directory to add spreads to")
    add_data_option(parser)
    add_out_options(parser)
    parser.add_argument("--road", default=None, help="road of every file: i80 or us101 (default: from each file name)")
    parser.add_argument(
        "--calibrate-on",
        nargs="+",
        default=None,
        metavar="PATH",
        help="calibrate the spreads on every vehicle of these recordings (e.g. your own real ones) instead of "
        "the model's validation vehicles; the manifest says which",
    )
    parser.add_argument(
        "--calibration",
        choices=("nll", "level", "student_t"),  # training.spread.CALIBRATION_RULES (which imports torch)
        default="nll",
        help="nll: per step and axis the factor of the best likelihood (default); level: the factor levelling "
        "the 1- and 2-sigma coverage misses (narrower where errors have heavy tails); student_t: answers' "
        "sigma become Student-t scales, nu per step and axis in the manifest, so that both the 68.3 %% and "
        "the 95.4 %% central intervals hold on the calibration windows (what trajpred train uses)",
    )
    parser.add_argument("--no-evaluate", action="store_true", help="skip the evaluation report")


def run(args: argparse.Namespace) -> int:
    from training.model_dir import choose_out_dir, code_revision
    from training.pipeline import add_spread_and_export

    revision = code_revision()
    out_dir = choose_out_dir(args.out, args.force, args.allow_dirty, revision)
    add_spread_and_export(
        args.model,
        args.data,
        out_dir,
        args.road,
        args.command_line,
        evaluate=not args.no_evaluate,
        revision=revision,
        calibrate_on=args.calibrate_on,
        rule=args.calibration,
    )
    return 0
