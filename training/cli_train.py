"""`trajpred train`: windows from NGSIM files, both networks and the ablation, ONNX export,
evaluation on the held-out vehicles, all into one model directory."""

from __future__ import annotations

import argparse

from training.data.sources import add_data_option
from training.model_dir import add_out_options


def configure(parser: argparse.ArgumentParser) -> None:
    add_data_option(parser)
    add_out_options(parser)
    parser.add_argument("--road", default=None, help="road of every file: i80 or us101 (default: from each file name)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the split and of training")
    parser.add_argument("--max-epochs", type=int, default=None)
    parser.add_argument("--batch-size", type=int, default=None)
    parser.add_argument(
        "--anticipation-s",
        type=float,
        default=None,
        help="label windows at most this long before a crossing as that change (default 3.0)",
    )
    parser.add_argument(
        "--fixed-label-lead",
        action="store_true",
        help="label every change from --anticipation-s before its crossing, not from its manoeuvre's start",
    )
    parser.add_argument(
        "--minutes-per-network",
        type=float,
        default=None,
        help="compute budget per network: minutes of --threads busy cores (default 9)",
    )
    parser.add_argument(
        "--class-weight-power",
        type=float,
        default=None,
        help="intention loss weights (1 / class frequency) ** this power (default 0.5; 1: inverse frequency)",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default 2)")
    parser.add_argument(
        "--balance-roads",
        action="store_true",
        help="draw each epoch's windows equally from every road (e.g. the twin's I-80 and its motorway)",
    )
    parser.add_argument(
        "--velocity-skip",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the trajectory networks predict lateral motion relative to constant velocity (the default), "
        "or with --no-velocity-skip relative to the last position (dual_lstm/4 and older)",
    )
    parser.add_argument(
        "--spread",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="fit the spread head, per-step sigma_x / sigma_y of every mode (the default), or not; "
        "`trajpred spread` adds one to a model later",
    )
    parser.add_argument(
        "--surroundings",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the networks also see the surrounding vehicles, leader and follower in the lane and the lanes "
        "beside at every step (the default), or with --no-surroundings the target's own motion only (the paper)",
    )
    parser.add_argument(
        "--short-histories",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the networks take histories of 1 to 5 s, trained on histories shortened at random (the default), "
        "or with --no-short-histories exactly 5 s (the paper)",
    )
    parser.add_argument(
        "--init-from",
        metavar="MODEL_DIR",
        default=None,
        help="start every network from this model's weights (its normalisation; new input columns at zero), "
        "e.g. a 5 s model to train for short histories; trained on the same data and split seed, or its "
        "validation vehicles are not held out",
    )
    parser.add_argument("--lr", type=float, default=None, help="Adadelta's starting learning rate (default 1.0)")
    parser.add_argument(
        "--lone-share",
        type=float,
        default=None,
        help="with --surroundings, the share of training windows seen as a lone track: every neighbour "
        "hidden, scene_observed 0 (default 0.25)",
    )
    parser.add_argument("--no-evaluate", action="store_true", help="skip the evaluation report")


def run(args: argparse.Namespace) -> int:
    from training.model_dir import choose_out_dir, code_revision
    from training.pipeline import train_and_export

    revision = code_revision()
    out_dir = choose_out_dir(args.out, args.force, args.allow_dirty, revision)

    overrides = {
        key: getattr(args, key)
        for key in ("max_epochs", "batch_size", "threads", "class_weight_power")
        if getattr(args, key) is not None
    }
    if args.balance_roads:
        overrides["balance_roads"] = True
    if args.velocity_skip is not None:
        overrides["velocity_skip"] = args.velocity_skip
    if args.spread is not None:
        overrides["spread"] = args.spread
    if args.surroundings is not None:
        overrides["surroundings"] = args.surroundings
    if args.short_histories is not None:
        overrides["short_histories"] = args.short_histories
    if args.init_from is not None:
        overrides["init_from"] = str(args.init_from)
    if args.lr is not None:
        overrides["lr"] = args.lr
    if args.lone_share is not None:
        if not 0.0 <= args.lone_share <= 1.0:
            parser_error = f"--lone-share must lie in [0, 1], got {args.lone_share}"
            raise SystemExit(f"trajpred train: {parser_error}")
        overrides["neighbour_scene_hide_p"] = args.lone_share
    if args.minutes_per_network is not None:
        overrides["max_minutes_per_network"] = args.minutes_per_network
    train_and_export(
        data=args.data,
        out_dir=out_dir,
        revision=revision,
        road=args.road,
        seed=args.seed,
        anticipation_s=args.anticipation_s,
        train_overrides=overrides,
        evaluate=not args.no_evaluate,
        fixed_label_lead=args.fixed_label_lead,
        command=args.command_line,
    )
    return 0
