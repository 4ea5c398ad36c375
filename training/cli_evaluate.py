"""`trajpred evaluate`: a model and the baselines on held-out vehicles: metrics.json, report.md, plots."""

from __future__ import annotations

import argparse

from training.data.sources import add_data_option


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, help="model directory (with manifest.json)")
    add_data_option(parser)
    parser.add_argument("--out", required=True, help="directory for metrics.json, report.md and the plots")
    parser.add_argument(
        "--split",
        choices=("test", "val", "all"),
        default="test",
        help="test: the vehicles the model's training held out (same files, same seed); all: every vehicle "
        "(for files the model never saw)",
    )
    parser.add_argument("--road", default=None, help="road of every file: i80 or us101 (default: from each file name)")


def run(args: argparse.Namespace) -> int:
    from training.pipeline import evaluate_model

    evaluate_model(
        model_dir=args.model,
        data=args.data,
        out_dir=args.out,
        split=args.split,
        road=args.road,
        command=args.command_line,
    )
    return 0
