"""A copy of a model that already predicts spreads, with its spreads calibrated anew: the same
networks, the same spread head, only the per-step factors (and, for "student_t", the distribution
and its degrees of freedom) refitted by training.spread.calibrate_scale.

    python scripts/recalibrate_spread.py --model model_store/dual_lstm/6 --data data/twin/*.txt \
        --out /tmp/spread_t/dual_lstm/6t [--calibration student_t] [--calibrate-on RECORDINGS]

On the model's validation vehicles, its split remade from --data (the files it was trained on, as
`trajpred spread` needs them), or on every vehicle of --calibrate-on (e.g. real recordings; --data
is then not needed). `trajpred spread` refuses a model with spreads: it fits a new head; this
keeps the head and changes what its sigma means. The copy is written without an evaluation:
`trajpred evaluate --model OUT ...` gives one.
"""

from __future__ import annotations

import argparse
import datetime as dt
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    from app.core.manifest import ModelDescription, load_manifest
    from training.data.windows import WindowSet
    from training.datasets import describe_data, load_splits
    from training.export import load_pytorch_networks, write_model_dir
    from training.model_dir import code_revision
    from training.pipeline import TRAINING_LOG, split_counts, window_config_from
    from training.prepare import network_inputs
    from training.spread import CALIBRATION_RULES, calibrate_scale, frozen_errors

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", type=Path, required=True, help="model directory whose spreads to recalibrate")
    p.add_argument("--data", nargs="+", default=None, metavar="PATH", help="the files the model was trained on")
    p.add_argument("--out", type=Path, required=True, help="model directory to write (must not exist)")
    p.add_argument("--calibration", choices=sorted(CALIBRATION_RULES), default="student_t")
    p.add_argument(
        "--calibrate-on", nargs="+", default=None, metavar="PATH", help="calibrate on every vehicle of these"
    )
    p.add_argument("--road", default=None, help="road of NGSIM-format files: i80 or us101 (default: from each name)")
    args = p.parse_args(argv)

    manifest = load_manifest(args.model)
    if not manifest.has_spread or manifest.training is None or manifest.data_split is None:
        p.error(f"{args.model}: not a model with spreads and the training windows to remake")
    if args.out.exists():
        p.error(f"{args.out} exists: choose another --out")
    if not (args.data or args.calibrate_on):
        p.error("give --data (the model's own validation vehicles) or --calibrate-on")
    window_config = window_config_from(manifest.training.windows)
    if args.calibrate_on:
        other = load_splits(args.calibrate_on, args.road, window_config, manifest.data_split.seed)
        windows = network_inputs(WindowSet.concatenate(list(other.windows.values())))
        on = f"every vehicle of {describe_data(args.calibrate_on)['description']} ({len(windows)} windows)"
    else:
        splits = load_splits(args.data, args.road, window_config, manifest.data_split.seed)
        if split_counts(splits.windows) != manifest.data_split.counts:
            p.error(f"--data do not remake {args.model}'s split: give the files it was trained on")
        windows, on = network_inputs(splits.windows["val"]), "the validation vehicles of the training data"

    networks = load_pytorch_networks(args.model)
    trajectory_net, intention_net = networks.pop("trajectory"), networks.pop("intention")
    calibration = calibrate_scale(trajectory_net, frozen_errors(trajectory_net, windows), args.calibration)
    calibration["on"] = on
    print(f"calibration ({args.calibration}) worst coverage miss {calibration['worst_coverage_miss']}", file=sys.stderr)

    revision = code_revision()
    command = "python " + " ".join([Path(sys.argv[0]).as_posix(), *(argv if argv is not None else sys.argv[1:])])
    spread_summary = dict(manifest.training.spread or {}) | {
        "calibration": calibration,
        "recalibrated_from": f"{manifest.name}/{manifest.version}",
        "recalibration_command": command,
    }
    kept = {key: value for key, value in dict(manifest).items() if key in ModelDescription.model_fields}
    description = ModelDescription(
        **kept
        | {
            "name": args.out.parent.name,
            "version": args.out.name,
            "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "code_revision": revision.label,
            "uncommitted_changes": list(revision.uncommitted),
            "training": manifest.training.model_copy(update={"spread": spread_summary}),
            "metrics": {},
        }
    )
    parity_inputs = windows.features_for("trajectory", trajectory_net.normalise.n_features, slice(0, 64))
    write_model_dir(
        args.out, intention_net, trajectory_net, description, parity_inputs, networks, spread_calibration=calibration
    )
    if (args.model / TRAINING_LOG).is_file():
        shutil.copyfile(args.model / TRAINING_LOG, args.out / TRAINING_LOG)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
